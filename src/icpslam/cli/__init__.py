"""The icpslam command line (``icpslam.cli.main``): one module per command, each thin: parse, call
:mod:`icpslam.runs`, print."""

from __future__ import annotations

import os
import signal
import sys
import threading
from types import FrameType

_DEFER_S = 0.05
"""How long an interrupt that arrived inside llvmlite waits before it is sent again."""


def on_sigint(signum: int, frame: FrameType | None) -> None:
    """Ctrl-C as Python's default handler takes it (KeyboardInterrupt), except inside llvmlite: numba compiles
    through callbacks that LLVM's C code makes (its object cache), and an exception raised in one cannot leave it:
    ctypes drops it and the C caller goes on with what the callback did not set, which crashed the process
    (SIGSEGV, CI on 0071121). There the interrupt waits: it is sent again a moment later, until it lands outside."""
    f = frame
    while f is not None:
        if f"{os.sep}llvmlite{os.sep}" in f.f_code.co_filename:
            later = threading.Timer(_DEFER_S, os.kill, (os.getpid(), signal.SIGINT))
            later.daemon = True
            later.start()
            return
        f = f.f_back
    raise KeyboardInterrupt


def entry() -> int:
    """The ``icpslam`` process (console script and ``python -m icpslam.cli``): :func:`icpslam.cli.main.main` with
    Ctrl-C handled at both ends of the process, where the command's own handler cannot see it.

    - While the command's modules load (a second or more on a loaded machine): ``interrupted``, exit code 130, as
      during a run (an uncaught KeyboardInterrupt would print an import traceback and kill the process).
    - Once the command has returned, its outputs are whole: an interrupt during the interpreter's shutdown (which
      restores the default handler, then joins threads for a few tenths of a second) would turn a finished run's
      exit code into a kill by SIGINT, so it is ignored from then on (SIG_IGN survives the shutdown).
    - Inside numba's compiler (llvmlite's callbacks) an interrupt waits until it can be raised (:func:`on_sigint`).
    """
    signal.signal(signal.SIGINT, on_sigint)
    try:
        from icpslam.cli.main import main
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    code = main()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code
