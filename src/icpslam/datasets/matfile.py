"""The numeric matrices of a MATLAB 5 ``.mat`` file (Bailey's simulator worlds), read with every size checked.

``scipy.io.loadmat`` trusts the sizes written in the file: a corrupted ``.mat`` (one flipped byte in a dimension)
made it crash the interpreter (a bus error, no Python exception to catch), which no error boundary can turn into
a message. This reader walks the format itself and only ever reads bytes that are in the file.

Format (MathWorks, "MAT-File Format", level 5): a 128-byte header (text, then the version and the endian indicator
``IM`` / ``MI``), then data elements, each an 8-byte tag (type, byte count; or the 4-byte "small element" form,
count in the upper 16 bits) and its data padded to 8 bytes. A variable is a miMATRIX element (14) holding array
flags (class in the low byte), dimensions, its name and the real part, possibly stored in a smaller type than its
class; miCOMPRESSED (15) wraps one element in zlib. Numeric classes are read (column-major, as MATLAB stores
them); other variables (char, cell, struct, sparse, complex) are skipped.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import DataFormatError
from icpslam.inputs import read_bytes

_MATRIX, _COMPRESSED = 14, 15
_NUMERIC_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
_NUMERIC_CLASSES = set(range(6, 16))  # mxDOUBLE .. mxUINT64


class _Elements:
    """The data elements of one buffer, each read with its size checked against the bytes present."""

    def __init__(self, path: Path, data: bytes, order: str) -> None:
        self.path, self.data, self.order = path, data, order

    def fail(self, what: str) -> DataFormatError:
        return DataFormatError(self.path, None, f"not a readable MATLAB 5 file: {what}")

    def next(self, pos: int) -> tuple[int, bytes, int]:
        """(type, payload, position of the next element) of the element at ``pos``."""
        if pos + 8 > len(self.data):
            raise self.fail(f"element tag cut off at byte {pos}")
        (word,) = struct.unpack_from(self.order + "I", self.data, pos)
        if word >> 16:  # small data element: type and count in one word, up to 4 bytes of data
            kind, count = word & 0xFFFF, word >> 16
            if count > 4:
                raise self.fail(f"small element of {count} bytes at byte {pos}")
            return kind, self.data[pos + 4 : pos + 4 + count], pos + 8
        kind, count = struct.unpack_from(self.order + "II", self.data, pos)
        end = pos + 8 + count
        if end > len(self.data):
            raise self.fail(f"an element of {count} bytes at byte {pos}, only {len(self.data) - pos - 8} follow")
        step = count if kind == _COMPRESSED else (count + 7) // 8 * 8
        return kind, self.data[pos + 8 : end], pos + 8 + step


def _matrix(elems: _Elements, payload: bytes) -> tuple[str, NDArray[np.float64] | None]:
    """(name, values) of a miMATRIX payload; values None for a variable that is not a real numeric array."""
    sub = _Elements(elems.path, payload, elems.order)
    kind, flags, pos = sub.next(0)
    if kind != 6 or len(flags) < 8:
        raise elems.fail("a matrix without its array flags")
    (word,) = struct.unpack_from(elems.order + "I", flags, 0)
    cls, is_complex = word & 0xFF, bool(word & 0x800)
    kind, dims_raw, pos = sub.next(pos)
    if kind != 5 or len(dims_raw) % 4 or not dims_raw:
        raise elems.fail("a matrix without its dimensions")
    dims = struct.unpack(elems.order + f"{len(dims_raw) // 4}i", dims_raw)
    if any(d < 0 for d in dims):
        raise elems.fail(f"negative dimensions {dims}")
    kind, name_raw, pos = sub.next(pos)
    name = name_raw.decode("ascii", "replace")
    if cls not in _NUMERIC_CLASSES or is_complex:
        return name, None
    kind, real, pos = sub.next(pos)
    if kind not in _NUMERIC_TYPES:
        raise elems.fail(f"variable {name!r}: data of type {kind}")
    dtype = np.dtype(_NUMERIC_TYPES[kind]).newbyteorder("<" if elems.order == "<" else ">")
    count = int(np.prod(dims, dtype=np.int64))
    if count * dtype.itemsize != len(real):
        raise elems.fail(f"variable {name!r}: dimensions {dims} need {count * dtype.itemsize} bytes, found {len(real)}")
    values = np.frombuffer(real, dtype=dtype, count=count).astype(np.float64)
    return name, values.reshape(dims, order="F")


def read_mat_matrices(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """The real numeric variables of a MATLAB 5 ``.mat`` file, by name, as float64 arrays (see the module
    docstring); a file of another version or a corrupt one is a :class:`DataFormatError` naming it."""
    p = Path(path)
    data = read_bytes(p, "a MATLAB 5 .mat file")
    if len(data) < 128:
        raise DataFormatError(p, None, f"not a MATLAB 5 file: {len(data)} bytes, shorter than its 128-byte header")
    if data[:6] == b"MATLAB" and b"7.3" in data[:116]:
        raise DataFormatError(p, None, "a MATLAB 7.3 (HDF5) file: save it with -v7 or -v6, or as CSV")
    endian = data[126:128]
    if endian not in (b"IM", b"MI"):
        raise DataFormatError(p, None, f"not a MATLAB 5 file: endian indicator {endian!r} (expected IM or MI)")
    elems = _Elements(p, data, "<" if endian == b"IM" else ">")
    out: dict[str, NDArray[np.float64]] = {}
    pos = 128
    while pos < len(data):
        kind, payload, pos = elems.next(pos)
        if kind == _COMPRESSED:
            try:
                inner = zlib.decompressobj().decompress(payload, len(data) * 64 + (1 << 20))
            except zlib.error as exc:
                raise elems.fail(f"a compressed element that does not decompress ({exc})") from None
            inner_elems = _Elements(p, inner, elems.order)
            kind, payload, _ = inner_elems.next(0)
        if kind == _MATRIX:
            name, values = _matrix(elems, payload)
            if values is not None:
                out[name] = values
    return out
