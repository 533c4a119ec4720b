"""The icpslam command line (``icpslam.cli.main``): one module per command, each thin: parse, call
:mod:`icpslam.runs`, print."""

from __future__ import annotations

import signal
import sys


def entry() -> int:
    """The ``icpslam`` process (console script and ``python -m icpslam.cli``): :func:`icpslam.cli.main.main` with
    Ctrl-C handled at both ends of the process, where the command's own handler cannot see it.

    - While the command's modules load (a second or more on a loaded machine): ``interrupted``, exit code 130, as
      during a run (an uncaught KeyboardInterrupt would print an import traceback and kill the process).
    - Once the command has returned, its outputs are whole: an interrupt during the interpreter's shutdown (which
      restores the default handler, then joins threads for a few tenths of a second) would turn a finished run's
      exit code into a kill by SIGINT, so it is ignored from then on (SIG_IGN survives the shutdown).
    """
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
