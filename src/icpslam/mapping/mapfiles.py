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

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.mapfiles import (
    MapYaml,
    encode_pgm,
    encode_png,
    read_image,
    read_map_yaml,
)
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.mapping.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid, OccupancyGridConfig
from icpslam.mapping.raytrace import bresenham_cells
from icpslam.outputs import atomic_open, write_bytes, write_text

UInt8Array = NDArray[np.uint8]
MAPSAVER_UNKNOWN = 205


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
