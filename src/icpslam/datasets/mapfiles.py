"""Image and map_server files, the formats themselves: PGM (P2 / P5, 8 and 16 bit) and PNG (8 bit grey / RGB /
RGBA, no external library needed) encoded and decoded, any image read (Pillow when installed, else the built-in
decoders), and the map_server YAML parsed. :mod:`icpslam.mapping.mapfiles` turns these into occupancy grids and
back; the 2D simulator reads worlds from them.
"""

from __future__ import annotations

import io
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DataFormatError, InputError, brief
from icpslam.inputs import read_bytes, read_yaml

UInt8Array = NDArray[np.uint8]


# ----------------------------------------------------------------------------------------------------- PGM


def encode_pgm(image: ArrayLike, comment: str = "") -> bytes:
    """Binary (P5) PGM bytes of an 8-bit or 16-bit grey image (row 0 = top)."""
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"PGM needs a 2-D grey image, got shape {img.shape}")
    if img.dtype == np.uint16:
        maxval, data = 65535, img.astype(">u2").tobytes()
    else:
        maxval, data = 255, np.asarray(img, dtype=np.uint8).tobytes()
    head = (
        "P5\n"
        + "".join(f"# {line}\n" for line in comment.splitlines() if line)
        + f"{img.shape[1]} {img.shape[0]}\n{maxval}\n"
    )
    return head.encode("ascii") + data


def decode_pgm(data: bytes, path: str | Path = "<bytes>") -> NDArray[Any]:
    """A PGM image (P5 binary 8/16-bit or P2 ASCII) as uint8 / uint16 (row 0 = top)."""
    if data[:2] not in (b"P5", b"P2"):
        raise DataFormatError(path, 1, f"not a PGM file (magic {data[:2]!r}, expected P5 or P2)")
    tokens: list[bytes] = []
    pos = 2
    while len(tokens) < 3:
        if pos >= len(data):
            raise DataFormatError(path, None, "PGM header ends early (expected width, height, maxval)")
        ch = data[pos : pos + 1]
        if ch == b"#":
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end + 1
        elif ch.isspace():
            pos += 1
        else:
            start = pos
            while pos < len(data) and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
                pos += 1
            tokens.append(data[start:pos])
    try:
        width, height, maxval = (int(t) for t in tokens)
    except ValueError:
        raise DataFormatError(path, None, f"PGM header values must be integers, got {tokens}") from None
    if width <= 0 or height <= 0 or not 0 < maxval < 65536:
        raise DataFormatError(path, None, f"bad PGM size {width}x{height} or maxval {maxval}")
    dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
    if data[:2] == b"P2":
        try:
            vals = np.array(data[pos:].split(), dtype=np.int64)
        except ValueError:
            raise DataFormatError(path, None, "P2 PGM pixel values must be integers") from None
        if vals.size < width * height:
            raise DataFormatError(path, None, f"P2 PGM has {vals.size} pixels, expected {width * height}")
        return vals[: width * height].reshape(height, width).astype(np.uint8 if maxval < 256 else np.uint16)
    pos += 1  # the single whitespace after maxval
    need = width * height * dtype.itemsize
    if len(data) - pos < need:
        raise DataFormatError(path, None, f"PGM pixel data truncated: {len(data) - pos} bytes, expected {need}")
    img = np.frombuffer(data, dtype=dtype, count=width * height, offset=pos).reshape(height, width)
    return img.astype(np.uint8 if maxval < 256 else np.uint16)


# ----------------------------------------------------------------------------------------------------- PNG


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF)


def encode_png(image: ArrayLike) -> bytes:
    """PNG bytes of an 8-bit grey (H, W) or RGB (H, W, 3) image (row 0 = top); no filtering, zlib level 6."""
    img = np.asarray(image, dtype=np.uint8)
    if img.ndim == 2:
        color, channels = 0, 1
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        color, channels = (2 if img.shape[2] == 3 else 6), img.shape[2]
    else:
        raise InputError(f"PNG needs (H, W), (H, W, 3) or (H, W, 4) uint8, got shape {img.shape}")
    h, w = img.shape[:2]
    rows = img.reshape(h, w * channels)
    raw = np.hstack([np.zeros((h, 1), dtype=np.uint8), rows]).tobytes()  # filter type 0 per row
    ihdr = struct.pack(">IIBBBBB", w, h, 8, color, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(raw, 6))
        + _png_chunk(b"IEND", b"")
    )


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def decode_png(data: bytes, path: str | Path = "<bytes>") -> UInt8Array:
    """Decode an 8-bit, non-interlaced PNG (grey, grey+alpha, RGB, RGBA) without third-party packages.

    Used when Pillow is not installed; filters 0-4 are supported (Average and Paeth rows in Python, slow for
    large images).
    """
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise DataFormatError(path, None, "not a PNG file")
    pos, idat, ihdr = 8, [], None
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        payload = data[pos + 8 : pos + 8 + length]
        if len(payload) < length:
            raise DataFormatError(path, None, f"PNG chunk {kind!r} truncated")
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", payload)
        elif kind == b"IDAT":
            idat.append(payload)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if ihdr is None:
        raise DataFormatError(path, None, "PNG has no IHDR chunk")
    w, h, depth, color, _, _, interlace = ihdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(color)
    if depth != 8 or channels is None or interlace:
        raise DataFormatError(path, None, f"unsupported PNG (bit depth {depth}, colour type {color}, interlace "
                              f"{interlace}); install Pillow to read it")  # fmt: skip
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as exc:
        raise DataFormatError(path, None, f"PNG image data corrupt: {brief(exc)}") from None
    stride = w * channels
    if len(raw) < h * (stride + 1):
        raise DataFormatError(path, None, "PNG image data truncated")
    out = np.zeros((h, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int64)
    for i in range(h):
        ftype = raw[i * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=i * (stride + 1) + 1).astype(np.int64)
        if ftype == 0:
            cur = line
        elif ftype == 2:
            cur = (line + prev) % 256
        elif ftype == 1:
            cur = line.copy()
            for c in range(channels):
                cur[c::channels] = np.cumsum(line[c::channels]) % 256
        elif ftype in (3, 4):
            cur = line.copy()
            for j in range(stride):
                a = int(cur[j - channels]) if j >= channels else 0
                b = int(prev[j])
                if ftype == 3:
                    pred = (a + b) // 2
                else:
                    c0 = int(prev[j - channels]) if j >= channels else 0
                    pred = _paeth(a, b, c0)
                cur[j] = (line[j] + pred) % 256
        else:
            raise DataFormatError(path, None, f"PNG row {i} has unknown filter type {ftype}")
        out[i] = cur
        prev = cur
    return out.reshape(h, w, channels) if channels > 1 else out.reshape(h, w)


def read_image(path: str | Path) -> NDArray[Any]:
    """An occupancy image (PGM, or PNG / other formats through Pillow if installed) as an integer array."""
    p = Path(path)
    data = read_bytes(p, "an occupancy image (PGM or PNG)")
    if data[:2] in (b"P5", b"P2"):
        return decode_pgm(data, p)
    try:
        from PIL import Image
    except ImportError:
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return decode_png(data, p)
        raise DataFormatError(p, None, "only PGM and PNG images can be read without Pillow") from None
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.mode == "I;16":
                return np.asarray(im, dtype=np.uint16)
            if im.mode in ("1", "P", "L;16", "LA", "PA"):
                return np.asarray(im.convert("L"))
            return np.asarray(im)
    except OSError as exc:
        # Pillow's "cannot identify image file <_io.BytesIO object at 0x...>" names an object, not the file
        reason = "not an image format Pillow can read" if "cannot identify image" in str(exc) else brief(exc)
        raise DataFormatError(p, None, f"cannot read image: {reason}") from None


# ----------------------------------------------------------------------------------------------------- ROS map


@dataclass(frozen=True, eq=False)
class MapYaml:
    """The fields of a map_server YAML file."""

    image_path: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str = "trinary"


def read_map_yaml(path: str | Path) -> MapYaml:
    """Parse a map_server YAML (the image path is resolved relative to the YAML file)."""
    p = Path(path)
    doc = read_yaml(p, "a map_server YAML (image, resolution, origin, ...)")
    if not isinstance(doc, dict):
        raise DataFormatError(p, None, "expected a mapping with image, resolution, origin, ...")
    missing = [k for k in ("image", "resolution", "origin") if k not in doc]
    if missing:
        raise DataFormatError(p, None, f"map YAML lacks {', '.join(missing)}")
    empty = [k for k in ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")
             if k in doc and doc[k] is None]  # fmt: skip
    if empty:
        raise DataFormatError(p, None, f"map YAML gives no value for {', '.join(empty)}")
    try:
        origin = tuple(float(v) for v in doc["origin"])
        res = float(doc["resolution"])
        occ = float(doc.get("occupied_thresh", 0.65))
        free = float(doc.get("free_thresh", 0.196))
        negate = bool(int(doc.get("negate", 0)))
    except (TypeError, ValueError) as exc:
        raise DataFormatError(p, None, f"bad map YAML value: {brief(exc)}") from None
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise DataFormatError(p, None, f"origin must be three finite numbers [x, y, yaw], got {doc['origin']!r}")
    if not (math.isfinite(res) and res > 0):
        raise DataFormatError(p, None, f"resolution must be a finite number of metres above 0, got {res!r}")
    if not 0.0 <= free < occ <= 1.0:
        raise DataFormatError(
            p, None, f"need 0 <= free_thresh < occupied_thresh <= 1, got free_thresh {free:g}, occupied_thresh {occ:g}"
        )
    image = Path(str(doc["image"]))
    image = image if image.is_absolute() else p.parent / image
    mode = str(doc.get("mode", "trinary"))
    if mode not in ("trinary", "scale", "raw"):
        raise DataFormatError(p, None, f"unknown map mode {mode!r} (trinary, scale, raw)")
    return MapYaml(image, res, (origin[0], origin[1], origin[2]), negate, occ, free, mode)
