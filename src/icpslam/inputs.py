"""Reading input files, the counterpart of :mod:`icpslam.outputs`: every way a file can fail to be read becomes a
:class:`~icpslam.errors.DataFormatError` (or :class:`~icpslam.errors.DataNotFoundError`) naming the path, the line
where known, and what was expected.

- :func:`require_file`: missing, a folder, a broken link -> one message each (a folder is not "no such file");
- :func:`read_bytes` / :func:`read_text`: unreadable (permissions, I/O), binary content in a text file (NUL or
  other control bytes: a ``.bin`` given as g2o, a YAML that is an image), bytes that are not UTF-8;
- :func:`iter_lines`: a text file streamed line by line, ``.bz2`` / ``.gz`` / ``.xz`` decompressed on the fly,
  a truncated or corrupt stream named with the last good line;
- :func:`read_yaml`: a YAML document, a syntax error named with its line;
- :func:`read_table`: a whitespace- (or comma-) separated numeric table, each row checked for its column count,
  numbers and finiteness.

Readers call these instead of ``Path.read_text`` / ``open``, so that the command line's catch-all for OS and
decoding errors (:func:`icpslam.cli.main.describe`) stays a last resort.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import re
import warnings
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from icpslam.errors import DataFormatError, DataNotFoundError, brief

# Control bytes that no text format read here contains (tab, newline, vertical tab, form feed, carriage return and
# escape are allowed): one of them means the file is binary (an image, a float32 scan, a compressed stream).
_BINARY = re.compile(rb"[\x00-\x08\x0e-\x1a\x1c-\x1f\x7f]")
_BINARY_TEXT = re.compile(r"[\x00-\x08\x0e-\x1a\x1c-\x1f\x7f]")

DECOMPRESSION_ERRORS: tuple[type[BaseException], ...] = (EOFError, lzma.LZMAError, zlib.error, gzip.BadGzipFile)
"""What a truncated or corrupt .bz2 / .gz / .xz stream raises while it is read (bz2 raises OSError too)."""


def require_file(path: str | Path, what: str = "a file") -> Path:
    """``path`` when it is an existing file; a folder, a missing path or a broken link is an error naming it and
    ``what`` was expected (a noun phrase with its article: "a g2o pose graph")."""
    p = Path(path)
    if p.is_dir():
        raise DataFormatError(p, None, f"is a folder, expected {what}")
    if not p.exists():
        if p.is_symlink():
            raise DataNotFoundError(f"{p}: a broken link, expected {what}")
        raise DataNotFoundError(f"{p}: no such file, expected {what}")
    return p


def unreadable(path: str | Path, exc: OSError) -> DataFormatError:
    """The error for a file that exists but cannot be read (permissions, an I/O error)."""
    return DataFormatError(path, None, f"cannot be read: {exc.strerror or exc}")


def read_bytes(path: str | Path, what: str = "a file") -> bytes:
    p = require_file(path, what)
    try:
        return p.read_bytes()
    except OSError as exc:
        raise unreadable(p, exc) from None


def decode_text(path: str | Path, data: bytes, what: str = "a text file") -> str:
    """``data`` (the bytes of ``path``) as text, or a DataFormatError naming the line of the first binary byte or
    of the first byte that is not UTF-8."""
    m = _BINARY.search(data)
    if m is not None:
        line = data[: m.start()].count(b"\n") + 1
        raise DataFormatError(
            path, line, f"binary content (byte 0x{data[m.start()]:02x} at offset {m.start()}), expected {what}"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise DataFormatError(
            path, line, f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}), expected {what}"
        ) from None


def read_text(path: str | Path, what: str = "a text file") -> str:
    """The text of ``path`` (see :func:`decode_text`); every failure names the path."""
    return decode_text(path, read_bytes(path, what), what)


@contextmanager
def open_text(path: str | Path, what: str = "a text file") -> Iterator[IO[str]]:
    """A text stream of ``path``, ``.bz2`` / ``.gz`` / ``.xz`` decompressed on the fly (strict UTF-8: use
    :func:`iter_lines`, which names the line of a decoding or decompression error)."""
    p = require_file(path, what)
    suffix = p.suffix.lower()
    raw: Any
    try:
        if suffix == ".bz2":
            raw = bz2.open(p, "rb")
        elif suffix == ".gz":
            raw = gzip.open(p, "rb")
        elif suffix == ".xz":
            raw = lzma.open(p, "rb")
        else:
            raw = open(p, "rb")
    except OSError as exc:
        raise unreadable(p, exc) from None
    try:
        yield io.TextIOWrapper(raw, encoding="utf-8", errors="strict", newline=None)
    finally:
        raw.close()


def iter_lines(path: str | Path, what: str = "a text file") -> Iterator[tuple[int, str]]:
    """(line number, line) of a possibly compressed text file, streamed. A truncated or corrupt compressed stream,
    bytes that are not UTF-8, binary content and a read error raise :class:`DataFormatError` naming the line."""
    p = Path(path)
    lineno = 0
    with open_text(p, what) as fh:
        it = iter(fh)
        while True:
            try:
                line = next(it)
            except StopIteration:
                return
            except UnicodeDecodeError:
                raise DataFormatError(
                    p, lineno + 1, f"not UTF-8 text after line {lineno} (binary content?), expected {what}"
                ) from None
            except DECOMPRESSION_ERRORS + (OSError,) as exc:
                if isinstance(exc, OSError) and p.suffix.lower() not in (".bz2", ".gz", ".xz"):
                    raise unreadable(p, exc) from None
                raise DataFormatError(
                    p, lineno + 1, f"compressed stream is truncated or corrupt after line {lineno} ({brief(exc)})"
                ) from None
            lineno += 1
            m = _BINARY_TEXT.search(line)
            if m is not None:
                raise DataFormatError(
                    p, lineno, f"binary content (byte 0x{ord(m.group()):02x} in the line), expected {what}"
                )
            yield lineno, line


def read_yaml(path: str | Path, what: str = "a YAML file") -> Any:
    """The YAML document of ``path``; a syntax error is a DataFormatError naming the line, in one line."""
    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise DataFormatError(path, None if mark is None else mark.line + 1, f"not valid YAML: {problem}") from None


def read_table(
    path: str | Path,
    columns: int | tuple[int, int],
    what: str,
    *,
    delimiter: str | None = None,
    comments: str = "#",
) -> NDArray[np.float64]:
    """A numeric table: one row per line (blank lines and ``comments`` skipped), ``columns`` numbers per row (or
    ``(min, max)``: the first row's width, in that range, for every row), every number finite. Errors name the
    file, the line and what was expected (``what``: e.g. "t v w")."""
    p = Path(path)
    text = read_text(p, f"a table of numbers ({what})")
    lo, hi = (columns, columns) if isinstance(columns, int) else columns
    # Fast path (numpy's parser); any doubt goes to the line-by-line check below, which names the bad line.
    if lo == hi:
        try:
            with warnings.catch_warnings():  # an empty table is answered below, not with numpy's warning
                warnings.simplefilter("ignore", UserWarning)
                a = np.loadtxt(io.StringIO(text), comments=comments, delimiter=delimiter, ndmin=2, dtype=np.float64)
        except ValueError:
            a = None
        if a is not None and a.size == 0:
            return np.zeros((0, hi))
        if a is not None and a.shape[1] == hi and np.all(np.isfinite(a)):
            return a
    rows: list[list[float]] = []
    width = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.split(comments, 1)[0] if comments else line
        parts = [q.strip() for q in s.split(delimiter)] if delimiter else s.split()
        if not parts or parts == [""]:
            continue
        if not lo <= len(parts) <= hi:
            need = str(lo) if lo == hi else f"{lo} to {hi}"
            raise DataFormatError(p, lineno, f"expected {need} numbers ({what}), found {len(parts)}")
        if width and len(parts) != width:
            raise DataFormatError(p, lineno, f"expected {width} numbers like the first row ({what}), got {len(parts)}")
        width = len(parts)
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            bad = next(x for x in parts if not is_float(x))
            raise DataFormatError(p, lineno, f"expected numbers ({what}), found {bad!r}") from None
        if not all(np.isfinite(vals)):
            col = next(k for k, v in enumerate(vals, 1) if not np.isfinite(v))
            raise DataFormatError(p, lineno, f"NaN or inf in column {col} ({what})")
        rows.append(vals)
    return np.asarray(rows, dtype=np.float64).reshape(-1, width or hi)


def is_float(token: str) -> bool:
    """Whether ``token`` parses as a float (to name the first bad token of a line)."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def table_row_line(path: str | Path, row: int, comments: str = "#") -> int | None:
    """The line number of data row ``row`` (0-based) of a table read by :func:`read_table`, for an error message
    about a value found after reading (a time that goes back, a duplicate id)."""
    n = -1
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        s = line.split(comments, 1)[0] if comments else line
        if s.strip():
            n += 1
            if n == row:
                return lineno
    return None
