"""Map files: ROS ``map_server`` PGM + YAML, PNG renders, ``.npz`` with the raw log-odds; image reading.

map_server format: an 8-bit image (row 0 = top = largest y) and a YAML with ``image``, ``resolution`` (m per
pixel), ``origin`` [x, y, yaw] (the world pose of the lower-left pixel's lower-left corner), ``negate``,
``occupied_thresh``, ``free_thresh`` and ``mode``. Loading follows map_server: p = (255 - v) / 255 (v / 255 if
negate), occupied if p > occupied_thresh, free if p < free_thresh, unknown otherwise. In ``trinary`` mode this
module writes occupied = 0, free = 254 and unknown = 205 (map_saver's values) unless 205 would not read back as
unknown under the thresholds (it reads as free with the paper's free_thresh 0.2), in which case the grey between
the thresholds is used (128 for 0.8 / 0.2); in ``scale`` mode v = round(255 (1 - p)), except cells that this
quantization would move across a threshold, which get their class's trinary value. Either way, loading gives
back exactly the cell classes that were saved, with the same resolution and origin. Every file is written
atomically.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.mapping.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid, OccupancyGridConfig
from icpslam.mapping.raytrace import bresenham_cells
from icpslam.outputs import atomic_open, write_bytes, write_text

UInt8Array = NDArray[np.uint8]
MAPSAVER_UNKNOWN = 205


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
        raise DataFormatError(path, None, f"PNG image data corrupt: {exc}") from None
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
    if not p.is_file():
        raise DataNotFoundError(f"{p}: no such image")
    data = p.read_bytes()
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
        raise DataFormatError(p, None, f"cannot read image: {exc}") from None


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


@dataclass(frozen=True, eq=False)
class RosMap:
    """A loaded map_server map, in grid orientation (row 0 = bottom = smallest y)."""

    classes: NDArray[np.int8]  # 100 occupied, 0 free, -1 unknown
    probability: NDArray[np.float64]  # p per pixel, (255 - v) / 255 (or v / 255 when negated)
    meta: MapYaml

    @property
    def resolution(self) -> float:
        return self.meta.resolution

    @property
    def origin(self) -> tuple[float, float, float]:
        return self.meta.origin


def read_map_yaml(path: str | Path) -> MapYaml:
    """Parse a map_server YAML (the image path is resolved relative to the YAML file)."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"{p}: no such map YAML")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise DataFormatError(p, None, f"invalid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise DataFormatError(p, None, "expected a mapping with image, resolution, origin, ...")
    missing = [k for k in ("image", "resolution", "origin") if k not in doc]
    if missing:
        raise DataFormatError(p, None, f"map YAML lacks {', '.join(missing)}")
    try:
        origin = tuple(float(v) for v in doc["origin"])
        res = float(doc["resolution"])
        occ = float(doc.get("occupied_thresh", 0.65))
        free = float(doc.get("free_thresh", 0.196))
        negate = bool(int(doc.get("negate", 0)))
    except (TypeError, ValueError) as exc:
        raise DataFormatError(p, None, f"bad map YAML value: {exc}") from None
    if len(origin) != 3 or res <= 0:
        raise DataFormatError(p, None, "origin must be [x, y, yaw] and resolution > 0")
    image = Path(str(doc["image"]))
    image = image if image.is_absolute() else p.parent / image
    mode = str(doc.get("mode", "trinary"))
    if mode not in ("trinary", "scale", "raw"):
        raise DataFormatError(p, None, f"unknown map mode {mode!r} (trinary, scale, raw)")
    return MapYaml(image, res, (origin[0], origin[1], origin[2]), negate, occ, free, mode)


def load_ros_map(path: str | Path) -> RosMap:
    """Load a map_server map (YAML + image) with map_server's classification rule."""
    meta = read_map_yaml(path)
    img = read_image(meta.image_path)
    if img.ndim == 3:
        img = img[..., : min(3, img.shape[2])].mean(axis=2)
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    v = np.flipud(np.asarray(img, dtype=np.float64))
    if meta.mode == "raw":
        classes = np.where(v > 100, UNKNOWN, v).astype(np.int8)
        prob = np.where(v > 100, np.nan, v / 100.0)
        return RosMap(classes, prob, meta)
    prob = v / scale if meta.negate else (scale - v) / scale
    classes = np.full(prob.shape, UNKNOWN, dtype=np.int8)
    classes[prob < meta.free_thresh] = FREE
    classes[prob > meta.occupied_thresh] = OCCUPIED
    return RosMap(classes, prob, meta)


def _unknown_value(occupied_thresh: float, free_thresh: float) -> int:
    p = (255.0 - MAPSAVER_UNKNOWN) / 255.0
    if free_thresh <= p <= occupied_thresh:
        return MAPSAVER_UNKNOWN
    return round(255.0 * (1.0 - (occupied_thresh + free_thresh) / 2.0))


def map_image(grid: OccupancyGrid, mode: Literal["trinary", "scale"] = "trinary") -> UInt8Array:
    """The grid as a map_server grey image, row 0 = top."""
    c = grid.config
    if mode == "trinary":
        img = np.full(grid.shape, _unknown_value(c.occupied_thresh, c.free_thresh), dtype=np.uint8)
        img[grid.free()] = 254
        img[grid.occupied()] = 0
    elif mode == "scale":
        img = np.rint(255.0 * (1.0 - grid.probability())).astype(np.uint8)
        # quantizing p to 1/255 can move a cell across a threshold: such cells get their class's trinary value
        p = (255.0 - img.astype(np.float64)) / 255.0
        classes = grid.classes()
        back = np.full(grid.shape, UNKNOWN, dtype=np.int8)
        back[p < c.free_thresh] = FREE
        back[p > c.occupied_thresh] = OCCUPIED
        wrong = back != classes
        fix = np.where(
            classes == OCCUPIED, 0, np.where(classes == FREE, 254, _unknown_value(c.occupied_thresh, c.free_thresh))
        )
        img[wrong] = fix[wrong].astype(np.uint8)
    else:
        raise InputError(f"mode must be 'trinary' or 'scale', got {mode!r}")
    return np.ascontiguousarray(np.flipud(img))


def save_ros_map(
    grid: OccupancyGrid,
    yaml_path: str | Path,
    *,
    image_name: str | None = None,
    mode: Literal["trinary", "scale"] = "trinary",
    origin_shift: tuple[float, float] = (0.0, 0.0),
) -> tuple[Path, Path]:
    """Write ``<name>.pgm`` and ``<name>.yaml`` (map_server format) atomically; returns (yaml, image) paths.
    ``origin_shift`` is added to the grid's origin (the sub-cell offset of a map loaded by :func:`load_grid`)."""
    yp = Path(yaml_path)
    img_name = image_name or (yp.stem + ".pgm")
    ip = yp.parent / img_name
    c = grid.config
    ox, oy = grid.origin[0] + origin_shift[0], grid.origin[1] + origin_shift[1]
    write_bytes(ip, encode_pgm(map_image(grid, mode), comment=f"CREATOR: icpslam {float(grid.resolution)!r} m/pix"))
    text = (
        f"image: {img_name}\n"
        f"mode: {mode}\n"
        f"resolution: {float(grid.resolution)!r}\n"
        f"origin: [{float(ox)!r}, {float(oy)!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {float(c.occupied_thresh)!r}\n"
        f"free_thresh: {float(c.free_thresh)!r}\n"
    )
    write_text(yp, text)
    return yp, ip


def grid_from_ros_map(
    m: RosMap, config: OccupancyGridConfig | None = None
) -> tuple[OccupancyGrid, tuple[float, float]]:
    """A map_server map (ours, slam_toolbox's, Cartographer's ``map_saver`` output with 205 = unknown) as a log-odds
    grid, and the sub-cell shift of its origin.

    Every cell gets the log-odds of its pixel's probability, clamped to [p_min, p_max]; unknown cells (as
    map_server classifies them under the file's own thresholds) get the prior, so they carry no evidence when
    grids are merged. The grid's thresholds are the file's, so ``grid.classes()`` gives back the file's classes.
    Our grids sit on a global lattice (origin = integer x resolution): the map's origin is rounded onto it and the
    remainder (at most half a cell each way) is returned, so that callers can keep metric positions exact
    (a point at p in the map's frame is at p - shift in the grid's frame)."""
    meta = m.meta
    if abs(meta.origin[2]) > 1e-12:
        raise InputError(
            f"{meta.image_path}: map origin yaw {meta.origin[2]} is not supported (only axis-aligned maps)"
        )
    base = config or OccupancyGridConfig()
    try:
        cfg = base.replace(resolution=meta.resolution, occupied_thresh=meta.occupied_thresh,
                           free_thresh=meta.free_thresh)  # fmt: skip
    except ValueError as exc:
        raise DataFormatError(meta.image_path, None, f"map thresholds cannot be used: {exc}") from None
    if not (cfg.p_min < cfg.free_thresh and cfg.occupied_thresh < cfg.p_max):
        raise InputError(f"{meta.image_path}: thresholds {cfg.free_thresh} / {cfg.occupied_thresh} must lie inside "
                         f"the clamp [{cfg.p_min}, {cfg.p_max}]")  # fmt: skip
    p = np.clip(np.nan_to_num(m.probability, nan=cfg.p_prior), cfg.p_min, cfg.p_max)
    L = np.log(p / (1.0 - p)).astype(np.float32)
    L[m.classes == UNKNOWN] = np.float32(np.log(cfg.p_prior / (1.0 - cfg.p_prior)))
    r = meta.resolution
    gx, gy = round(meta.origin[0] / r), round(meta.origin[1] / r)
    shift = (float(meta.origin[0] - gx * r), float(meta.origin[1] - gy * r))
    return OccupancyGrid(cfg, offset=(gx, gy), log_odds=L), shift


def load_grid(path: str | Path) -> tuple[OccupancyGrid, tuple[float, float]]:
    """A grid from an icpslam ``.npz`` (exact log-odds) or a map_server YAML (:func:`grid_from_ros_map`), with the
    sub-cell shift of its origin ((0, 0) for ``.npz``)."""
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        return grid_from_ros_map(load_ros_map(p))
    if p.suffix.lower() == ".npz":
        return load_npz(p), (0.0, 0.0)
    raise InputError(f"{p}: expected a map_server .yaml or an icpslam .npz grid")


# ----------------------------------------------------------------------------------------------------- PNG render


def render_image(
    grid: OccupancyGrid,
    *,
    style: Literal["trinary", "probability"] = "trinary",
    trajectory: ArrayLike | None = None,
    color: tuple[int, int, int] = (220, 30, 30),
) -> UInt8Array:
    """A picture of the grid (row 0 = top): black occupied, white free, grey unknown (or 255 (1 - p) grey),
    with an optional (N, 2+) trajectory drawn on it (RGB then)."""
    if style == "trinary":
        grey = np.full(grid.shape, 205, dtype=np.uint8)
        grey[grid.free()] = 255
        grey[grid.occupied()] = 0
    elif style == "probability":
        grey = np.rint(255.0 * (1.0 - grid.probability())).astype(np.uint8)
    else:
        raise InputError(f"style must be 'trinary' or 'probability', got {style!r}")
    if trajectory is None:
        return np.ascontiguousarray(np.flipud(grey))

    rgb = np.repeat(grey[..., None], 3, axis=2)
    T = np.asarray(trajectory, dtype=float)
    T = T[np.all(np.isfinite(T[:, :2]), axis=1)]
    if T.shape[0] >= 2:
        cells = grid.world_to_cell(T[:, :2])
        _, x, y = bresenham_cells(cells[:-1, 0], cells[:-1, 1], cells[1:, 0], cells[1:, 1])
        ok = (x >= 0) & (x < grid.shape[1]) & (y >= 0) & (y < grid.shape[0])
        rgb[y[ok], x[ok]] = color
    return np.ascontiguousarray(np.flipud(rgb))


def save_png(grid: OccupancyGrid, path: str | Path, **kwargs: Any) -> Path:
    """Write :func:`render_image` as a PNG, atomically."""
    return write_bytes(path, encode_png(render_image(grid, **kwargs)))


# ----------------------------------------------------------------------------------------------------- npz


def save_npz(grid: OccupancyGrid, path: str | Path) -> Path:
    """Raw float32 log-odds, the lattice offset and the grid config in a compressed ``.npz``, atomically."""
    p = Path(path)
    with atomic_open(p, "wb") as fh:
        np.savez_compressed(
            fh,
            log_odds=grid.log_odds,
            offset=np.array(grid.offset, dtype=np.int64),
            resolution=np.array(grid.resolution),
            config=np.array(json.dumps(grid.config.model_dump(mode="json"))),
        )
    return p


def load_npz(path: str | Path) -> OccupancyGrid:
    """An :class:`OccupancyGrid` back from :func:`save_npz` (bit-identical log-odds)."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"{p}: no such grid file")
    try:
        with np.load(p, allow_pickle=False) as z:
            L = z["log_odds"]
            offset = tuple(int(v) for v in z["offset"])
            config = OccupancyGridConfig.create(**json.loads(str(z["config"])))
    except (KeyError, ValueError, OSError) as exc:
        raise DataFormatError(p, None, f"not an icpslam grid .npz: {exc}") from None
    return OccupancyGrid(config, offset=(offset[0], offset[1]), log_odds=L)
