"""Single point-cloud files: PCD (ascii, binary, binary_compressed), PLY, NPY and KITTI-style BIN; readers and
atomic writers.

Readers return named per-point arrays (``dict[str, ndarray]``, PCD ``COUNT > 1`` fields as (N, count)); turn them
into a :class:`~icpslam.datasets.lidar.LidarScan` with :func:`read_scan_file`. The PCD reader is our own (not
``pypcd4``): it checks the header against the data (``WIDTH * HEIGHT == POINTS``, the byte count of binary data,
the line count of ascii data, the sizes of the compressed block) and names the file in every error, where
pypcd4 reads a short buffer or fails with a bare numpy message. LZF (binary_compressed) goes through the
``lzf`` module (python-neo-lzf). PLY goes through ``plyfile``.

PCD binary_compressed layout: ``uint32 compressed_size, uint32 uncompressed_size`` after the header, then an LZF
block whose decompressed bytes hold each field's column in turn (all x, then all y, ...), not interleaved points.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.kitti import write_velodyne_bin
from icpslam.datasets.lidar import LidarScan, NanPolicy, TimeUnit, scan_from_fields
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, InputError, brief
from icpslam.inputs import read_bytes, read_table, require_file
from icpslam.outputs import atomic_open

FloatArray = NDArray[np.float64]

Fields = dict[str, NDArray[Any]]
PcdEncoding = Literal["ascii", "binary", "binary_compressed"]

_PCD_TYPES: dict[tuple[str, int], str] = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _exists(path: str | Path) -> Path:
    return require_file(path, "a point-cloud file")


# ------------------------------------------------------------------------------------------------------ PCD


def _pcd_header(p: Path, blob: bytes) -> tuple[dict[str, list[str]], int, int]:
    """Parse the header: (values per key, byte offset of the data, line number of the DATA line)."""
    header: dict[str, list[str]] = {}
    pos = 0
    lineno = 0
    while True:
        end = blob.find(b"\n", pos)
        if end < 0:
            raise DataFormatError(p, lineno + 1, "header ends before its DATA line")
        lineno += 1
        try:
            line = blob[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise DataFormatError(p, lineno, "non-ASCII bytes in the PCD header") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        key = key.upper()
        if key not in _PCD_KEYS:
            raise DataFormatError(p, lineno, f"unknown PCD header keyword {key!r}")
        header[key] = vals
        if key == "DATA":
            return header, pos, lineno


def _pcd_int(p: Path, header: dict[str, list[str]], key: str, default: int | None = None) -> int:
    vals = header.get(key)
    if not vals:
        if default is None:
            raise DataFormatError(p, None, f"PCD header has no {key}")
        return default
    try:
        v = int(vals[0])
    except ValueError:
        raise DataFormatError(p, None, f"PCD {key} is not an integer: {vals[0]!r}") from None
    if v < 0:
        raise DataFormatError(p, None, f"PCD {key} is negative: {v}")
    return v


def _pcd_dtype(p: Path, header: dict[str, list[str]]) -> tuple[np.dtype[Any], list[str]]:
    names = header.get("FIELDS")
    if not names:
        raise DataFormatError(p, None, "PCD header has no FIELDS")
    sizes = header.get("SIZE", [])
    types = header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * len(names))
    if not (len(sizes) == len(types) == len(counts) == len(names)):
        raise DataFormatError(
            p,
            None,
            f"PCD header: {len(names)} FIELDS but {len(sizes)} SIZE, {len(types)} TYPE, {len(counts)} COUNT",
        )
    formats = []
    out_names = []
    for k, (name, size, typ, cnt) in enumerate(zip(names, sizes, types, counts, strict=True)):
        try:
            code = _PCD_TYPES[(typ.upper(), int(size))]
            c = int(cnt)
        except (KeyError, ValueError):
            raise DataFormatError(p, None, f"PCD field {name!r}: unsupported TYPE {typ} SIZE {size}") from None
        if c < 1:
            raise DataFormatError(p, None, f"PCD field {name!r}: COUNT {c}")
        # "_" marks padding; several padding fields may appear, so give them unique names.
        fname = f"__pad{k}" if name == "_" else name
        out_names.append(fname)
        formats.append((fname, code, (c,)) if c > 1 else (fname, code))
    return np.dtype(formats), out_names


def read_pcd(path: str | Path) -> Fields:
    """Named per-point arrays of a PCD file (padding fields ``_`` dropped)."""
    p = Path(path)
    blob = read_bytes(p, "a PCD point cloud")
    header, offset, data_line = _pcd_header(p, blob)
    dtype, names = _pcd_dtype(p, header)
    width = _pcd_int(p, header, "WIDTH")
    height = _pcd_int(p, header, "HEIGHT", 1)
    n = _pcd_int(p, header, "POINTS", width * height)
    if n != width * height:
        raise DataFormatError(p, None, f"PCD header: POINTS {n} but WIDTH x HEIGHT = {width} x {height}")
    encoding = (header["DATA"] or [""])[0].lower()
    body = blob[offset:]
    if encoding == "ascii":
        arr = _pcd_ascii(p, body, dtype, n, data_line)
    elif encoding == "binary":
        need = n * dtype.itemsize
        if len(body) < need:
            raise DataFormatError(
                p,
                None,
                f"header says {n} points ({need} bytes of {dtype.itemsize}) but the data holds {len(body)} bytes "
                f"({len(body) // max(dtype.itemsize, 1)} whole points)",
            )
        if len(body) > need and body[need:].strip(b"\n\r\t \x00"):
            raise DataFormatError(
                p, None, f"header says {n} points ({need} bytes) but {len(body) - need} more bytes follow"
            )
        arr = np.frombuffer(body, dtype=dtype, count=n)
    elif encoding == "binary_compressed":
        arr = _pcd_compressed(p, body, dtype, n)
    else:
        raise DataFormatError(p, data_line, f"unknown PCD DATA encoding {encoding!r}")
    return {name: np.asarray(arr[name]) for name in names if not name.startswith("__pad")}


def _pcd_ascii(p: Path, body: bytes, dtype: np.dtype[Any], n: int, data_line: int) -> NDArray[Any]:
    names = dtype.names or ()
    width = sum(int(np.prod(dtype[k].shape)) if dtype[k].shape else 1 for k in range(len(names)))
    try:
        flat = np.array(body.split(), dtype=np.float64)
    except ValueError:
        raise DataFormatError(p, None, "ascii PCD data contains a value that is not a number") from None
    if flat.size != n * width:
        # Say what is wrong: the number of points, or the first line with the wrong number of values.
        lines = [ln for ln in body.split(b"\n") if ln.strip()]
        if len(lines) != n:
            raise DataFormatError(p, None, f"header says {n} points but the ascii data has {len(lines)} lines")
        for k, ln in enumerate(lines):
            if len(ln.split()) != width:
                raise DataFormatError(
                    p, data_line + 1 + k, f"expected {width} values per point, found {len(ln.split())}"
                )
        raise DataFormatError(p, None, f"expected {n * width} values, found {flat.size}")
    flat = flat.reshape(n, width)
    out = np.zeros(n, dtype=dtype)
    col = 0
    for k, name in enumerate(names):
        c = int(np.prod(dtype[k].shape)) if dtype[k].shape else 1
        vals = flat[:, col : col + c]
        out[name] = vals if c > 1 else vals[:, 0]
        col += c
    return out


def _pcd_compressed(p: Path, body: bytes, dtype: np.dtype[Any], n: int) -> NDArray[Any]:
    import lzf

    if len(body) < 8:
        raise DataFormatError(p, None, "binary_compressed data shorter than its 8-byte size header")
    csize, usize = struct.unpack("<II", body[:8])
    need = n * dtype.itemsize
    if usize != need:
        raise DataFormatError(
            p, None, f"header says {n} points ({need} bytes) but the compressed block unpacks to {usize} bytes"
        )
    if len(body) - 8 < csize:
        raise DataFormatError(p, None, f"compressed block of {csize} bytes, only {len(body) - 8} in the file")
    if need == 0:
        return np.zeros(0, dtype=dtype)
    try:
        raw = lzf.decompress(body[8 : 8 + csize], usize)
    except ValueError as exc:
        raise DataFormatError(p, None, f"LZF decompression failed: {brief(exc)}") from None
    if raw is None or len(raw) != usize:
        raise DataFormatError(p, None, f"LZF block unpacked to {0 if raw is None else len(raw)} of {usize} bytes")
    out = np.zeros(n, dtype=dtype)
    off = 0
    for k, name in enumerate(dtype.names or ()):
        sub = dtype[k]
        nbytes = sub.itemsize * n
        out[name] = np.frombuffer(raw, dtype=sub.base, count=n * max(1, int(np.prod(sub.shape))), offset=off).reshape(
            (n, *sub.shape)
        )
        off += nbytes
    return out


def _as_structured(fields: Mapping[str, ArrayLike]) -> NDArray[Any]:
    if not fields:
        raise InputError("no fields to write")
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    n = next(iter(arrays.values())).shape[0]
    fmt = []
    for k, a in arrays.items():
        if a.shape[0] != n:
            raise InputError(f"field {k!r} has {a.shape[0]} rows, expected {n}")
        if a.dtype == np.float64 and k.lower() in ("x", "y", "z", "intensity", "reflectance"):
            a = a.astype(np.float32)  # 1 um at 10 km: float32 is enough for sensor-frame maps
            arrays[k] = a
        if a.dtype.kind not in "fiu":
            raise InputError(f"field {k!r}: dtype {a.dtype} cannot be written")
        fmt.append((k, a.dtype.newbyteorder("<"), a.shape[1:]) if a.ndim > 1 else (k, a.dtype.newbyteorder("<")))
    out = np.zeros(n, dtype=fmt)
    for k, a in arrays.items():
        out[k] = a
    return out


def _points_fields(
    points: ArrayLike, intensity: ArrayLike | None = None, extra: Mapping[str, ArrayLike] | None = None
) -> dict[str, NDArray[Any]]:
    P = np.asarray(points)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"points must be (N, 3), got shape {P.shape}")
    out: dict[str, NDArray[Any]] = {"x": P[:, 0], "y": P[:, 1], "z": P[:, 2]}
    if intensity is not None:
        out["intensity"] = np.asarray(intensity).reshape(-1)
    for k, v in (extra or {}).items():
        out[k] = np.asarray(v)
    return out


def write_pcd(
    path: str | Path,
    fields: Mapping[str, ArrayLike],
    encoding: PcdEncoding = "binary",
    viewpoint: ArrayLike | None = None,
) -> Path:
    """Write named per-point arrays as a PCD v0.7 file (one row, WIDTH = POINTS), atomically."""
    import lzf

    arr = _as_structured(fields)
    n = arr.shape[0]
    dt = arr.dtype
    sizes, types, counts = [], [], []
    for k in range(len(dt.names or ())):
        sub = dt[k]
        sizes.append(str(sub.base.itemsize))
        types.append({"f": "F", "u": "U", "i": "I"}[sub.base.kind])
        counts.append(str(int(np.prod(sub.shape)) if sub.shape else 1))
    vp = np.asarray(viewpoint if viewpoint is not None else [0, 0, 0, 1, 0, 0, 0], dtype=float)
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(dt.names or ())}\nSIZE {' '.join(sizes)}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join(counts)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT {' '.join(f'{v:g}' for v in vp)}\n"
        f"POINTS {n}\nDATA {encoding}\n"
    )
    with atomic_open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        if encoding == "binary":
            fh.write(arr.tobytes())
        elif encoding == "ascii":
            cols = []
            fmts = []
            for k, name in enumerate(dt.names or ()):
                sub = dt[k]
                a = arr[name].reshape(n, -1)
                cols.append(a)
                f = "%.9g" if sub.base.kind == "f" else "%d"
                fmts.extend([f] * a.shape[1])
            if n:
                table = np.hstack([c.astype(np.float64) if c.dtype.kind == "f" else c for c in cols])
                np.savetxt(fh, table, fmt=fmts)
        elif encoding == "binary_compressed":
            raw = b"".join(np.ascontiguousarray(arr[name]).tobytes() for name in dt.names or ())
            comp = lzf.compress(raw, len(raw) + len(raw) // 16 + 64) if raw else b""
            fh.write(struct.pack("<II", len(comp), len(raw)))
            fh.write(comp)
        else:
            raise InputError(f"unknown PCD encoding {encoding!r}: ascii, binary or binary_compressed")
    return Path(path)


# ------------------------------------------------------------------------------------------------------ PLY


def read_ply(path: str | Path) -> Fields:
    """Named per-point arrays of the ``vertex`` element of a PLY file (through plyfile)."""
    from plyfile import PlyData

    p = _exists(path)
    try:
        ply = PlyData.read(str(p))
        names = [e.name for e in ply.elements]
        if "vertex" not in names:
            raise DataFormatError(p, None, f"no 'vertex' element in the PLY file (elements: {names})")
        el = ply["vertex"]
        return {prop.name: np.asarray(el[prop.name]) for prop in el.properties}
    except DataFormatError:
        raise
    except Exception as exc:  # plyfile raises PlyParseError, ValueError, struct errors...
        raise DataFormatError(p, None, f"cannot parse PLY: {brief(exc)}") from None


def write_ply(path: str | Path, fields: Mapping[str, ArrayLike], binary: bool = True) -> Path:
    """Write named per-point arrays as the ``vertex`` element of a PLY file, atomically."""
    from plyfile import PlyData, PlyElement

    arr = _as_structured(fields)
    el = PlyElement.describe(arr, "vertex")
    with atomic_open(path, "wb") as fh:
        PlyData([el], text=not binary, byte_order="<").write(fh)
    return Path(path)


# --------------------------------------------------------------------------------------------- NPY and BIN


def read_npy(path: str | Path) -> Fields:
    """A .npy scan: a structured array with x, y, z (+ ...) fields, or an (N, 3+) array (x y z [intensity [t]])."""
    p = _exists(path)
    try:
        a = np.load(p, allow_pickle=False)
    except Exception as exc:  # numpy parses the header with ast: SyntaxError, TokenError, ValueError, EOFError...
        raise DataFormatError(p, None, f"cannot read .npy: {brief(exc)}") from None
    if a.dtype.names:
        return {name: np.asarray(a[name]).reshape(-1) for name in a.dtype.names}
    if a.ndim != 2 or a.shape[1] < 3:
        raise DataFormatError(p, None, f"expected an (N, 3+) array or structured array, got shape {a.shape}")
    names = ["x", "y", "z", "intensity", "t"][: a.shape[1]]
    if a.shape[1] > 5:
        names += [f"f{k}" for k in range(5, a.shape[1])]
    out: Fields = {name: a[:, k] for k, name in enumerate(names)}
    if "t" in out:
        out["t"] = out["t"].astype(np.float64)  # a float column of seconds, not integer ns
    return out


def read_bin(path: str | Path, columns: int = 4) -> Fields:
    """A float32 .bin scan with ``columns`` values per point (KITTI: 4 = x y z reflectance)."""
    p = Path(path)
    step = 4 * columns
    data = read_bytes(p, f"a float32 .bin scan ({columns} values per point)")
    size = len(data)
    if size % step:
        raise DataFormatError(p, None, f"size {size} bytes is not a multiple of {step} ({columns} float32 per point)")
    a = np.frombuffer(data, dtype=np.float32).reshape(-1, columns)
    names = ["x", "y", "z", "intensity", "t"][:columns] + [f"f{k}" for k in range(5, columns)]
    return {name: a[:, k] for k, name in enumerate(names)}


def write_npy(path: str | Path, fields: Mapping[str, ArrayLike]) -> Path:
    """Write named per-point arrays as a structured .npy, atomically."""
    arr = _as_structured(fields)
    with atomic_open(path, "wb") as fh:
        np.save(fh, arr, allow_pickle=False)
    return Path(path)


# ----------------------------------------------------------------------------------------------- dispatch

CLOUD_SUFFIXES = (".pcd", ".ply", ".npy", ".bin")


def read_cloud_fields(path: str | Path, bin_columns: int = 4) -> Fields:
    """Named per-point arrays of any supported single-cloud file, chosen by suffix."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pcd":
        return read_pcd(p)
    if suffix == ".ply":
        return read_ply(p)
    if suffix == ".npy":
        return read_npy(p)
    if suffix == ".bin":
        return read_bin(p, bin_columns)
    raise DataFormatError(p, None, f"unsupported point-cloud suffix {suffix!r} (known: {' '.join(CLOUD_SUFFIXES)})")


@register_reader(
    "cloud_file",
    kind="pointcloud",
    suffixes=CLOUD_SUFFIXES,
    description="one point cloud: PCD (ascii/binary/binary_compressed), PLY, NPY, float32 BIN",
)
def read_scan_file(
    path: str | Path,
    *,
    stamp: float = 0.0,
    index: int = 0,
    time_field: str | None = None,
    time_unit: TimeUnit = "auto",
    nan_policy: NanPolicy = "drop",
    bin_columns: int = 4,
    warn_no_time: bool = False,
) -> LidarScan:
    """One cloud file as a :class:`LidarScan` (non-finite points dropped and counted unless ``nan_policy="raise"``)."""
    fields = read_cloud_fields(path, bin_columns)
    return scan_from_fields(
        fields,
        source=str(path),
        stamp=stamp,
        index=index,
        time_field=time_field,
        time_unit=time_unit,
        nan_policy=nan_policy,
        warn_no_time=warn_no_time,
    )


def write_scan(
    path: str | Path,
    scan: LidarScan,
    encoding: PcdEncoding = "binary",
    world: bool = False,
) -> Path:
    """Write a scan (points, intensity, per-point time ``t`` in seconds, ring) as PCD/PLY/NPY/BIN by suffix.

    With ``world=True`` the points are transformed by ``scan.T_world_lidar`` first.
    """
    P = scan.points
    if world:
        if scan.T_world_lidar is None:
            raise InputError(f"{scan.source}: no T_world_lidar to write the scan in the world frame")
        P = P @ scan.T_world_lidar[:3, :3].T + scan.T_world_lidar[:3, 3]
    extra: dict[str, ArrayLike] = {}
    if scan.times is not None:
        extra["t"] = scan.times.astype(np.float32)
    if scan.ring is not None:
        extra["ring"] = scan.ring.astype(np.uint16)
    fields = _points_fields(P, scan.intensity, extra)
    return write_cloud(path, fields, encoding)


def write_cloud(path: str | Path, fields: Mapping[str, ArrayLike], encoding: PcdEncoding = "binary") -> Path:
    """Write named per-point arrays to ``path``, format from the suffix (.pcd, .ply, .npy, .bin)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pcd":
        return write_pcd(p, fields, encoding)
    if suffix == ".ply":
        return write_ply(p, fields, binary=encoding != "ascii")
    if suffix == ".npy":
        return write_npy(p, fields)
    if suffix == ".bin":
        low = {k.lower(): k for k in fields}
        P = np.column_stack([np.asarray(fields[low[a]]) for a in ("x", "y", "z")])
        ik = next((low[k] for k in ("intensity", "reflectance") if k in low), None)
        return write_velodyne_bin(p, P, None if ik is None else fields[ik])
    raise InputError(f"{p}: unsupported suffix {suffix!r} (known: {' '.join(CLOUD_SUFFIXES)})")


def write_map(
    path: str | Path,
    points: ArrayLike,
    intensity: ArrayLike | None = None,
    normals: ArrayLike | None = None,
    encoding: PcdEncoding = "binary",
) -> Path:
    """Write a point map (N, 3) with optional intensity and normals to PLY or PCD (by suffix), atomically."""
    extra: dict[str, ArrayLike] = {}
    if normals is not None:
        Nn = np.asarray(normals, dtype=np.float32)
        extra = {"normal_x": Nn[:, 0], "normal_y": Nn[:, 1], "normal_z": Nn[:, 2]}
    return write_cloud(path, _points_fields(points, intensity, extra), encoding)


_TEXT_SUFFIXES = (".txt", ".csv", ".xyz", ".pts")


def read_points(path: str | Path) -> FloatArray:
    """An (N, 2) or (N, 3) cloud (``icpslam register pair``) from a text file (2 or 3+ columns; x y [z] first) or
    a PCD / PLY / NPY / BIN."""
    path = require_file(path, "a point-cloud file")
    if path.suffix.lower() in _TEXT_SUFFIXES:
        delimiter = "," if path.suffix.lower() == ".csv" else None
        data = read_table(path, (2, 64), "x y [z] ... per point", delimiter=delimiter)
        return np.asarray(data[:, :3] if data.shape[1] >= 3 else data[:, :2], dtype=float)
    return read_scan_file(path).points
