"""The laserazos scan-pairs reader on small files written here: parsing, and every kind of bad input."""

from __future__ import annotations

import bz2
import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from icpslam.datasets.laserazos import read_laserazos_pairs, scan_points
from icpslam.datasets.registry import reader_for
from icpslam.errors import DataFormatError, DataNotFoundError

NRAYS = 5
THETA = np.linspace(-np.pi / 2, np.pi / 2, NRAYS).tolist()


def header(**changes: Any) -> dict[str, Any]:
    h: dict[str, Any] = {"format": "csm-displaced-copy-pairs/1", "name": "tiny", "nrays": NRAYS, "theta": THETA}
    h.update(changes)
    return h


def pair(i: int = 0, **changes: Any) -> dict[str, Any]:
    p: dict[str, Any] = {
        "id": i,
        "scan": i,
        "ref": [1.0, 2.0, None, 3.0, 4.0],
        "sens": [1.01, 1.99, None, 3.0, 4.02],
        "first_guess": [0.05, -0.02, 0.03],
        "true": [0.0, 0.0, 0.0],
    }
    p.update(changes)
    return p


def write(path: Path, lines: list[Any]) -> Path:
    text = "\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n"
    if path.name.endswith(".bz2"):
        path.write_bytes(bz2.compress(text.encode()))
    elif path.name.endswith(".gz"):
        path.write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["pairs_tiny.jsonl", "pairs_tiny.jsonl.bz2", "pairs_tiny.jsonl.gz"])
def test_reads_pairs_and_invalid_rays(tmp_path: Path, name: str) -> None:
    path = write(tmp_path / name, [header(n_pairs=2, sigma=0.01), pair(0), pair(1, first_guess=[0.1, 0.2, -0.05])])
    ps = read_laserazos_pairs(path)
    assert len(ps) == 2 and ps.name == "tiny" and ps.sigma == pytest.approx(0.01)
    p = ps[1]
    assert p.id == 1 and np.isnan(p.ref[2]) and p.ref[3] == 3.0
    np.testing.assert_allclose(p.first_guess, [0.1, 0.2, -0.05])
    pts = p.ref_points()
    assert pts.shape == (4, 2)  # the null ray is dropped, the others stay in ray order
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(pts[0], [0.0, -1.0], atol=1e-12)  # first ray at -90 deg
    T = p.T_ref_sens_guess
    assert T.shape == (3, 3) and T[0, 2] == pytest.approx(0.1) and T[1, 0] == pytest.approx(np.sin(-0.05))


def test_registry_finds_the_reader(tmp_path: Path) -> None:
    path = write(tmp_path / "pairs_x.jsonl.bz2", [header(), pair()])
    info = reader_for(path, kind="scan_pairs")
    assert info.name == "laserazos_pairs"
    assert len(info.func(path)) == 1


def test_scan_points_drops_nonpositive_and_nan() -> None:
    pts, idx = scan_points(np.array([1.0, np.nan, 0.0, -1.0, 2.0]), np.zeros(5))
    assert idx.tolist() == [0, 4]
    np.testing.assert_allclose(pts, [[1.0, 0.0], [2.0, 0.0]])


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError):
        read_laserazos_pairs(tmp_path / "nope.jsonl")


def test_empty_file(tmp_path: Path) -> None:
    (tmp_path / "e.jsonl").write_text("\n\n")
    with pytest.raises(DataFormatError, match="empty file"):
        read_laserazos_pairs(tmp_path / "e.jsonl")


@pytest.mark.parametrize(
    ("head", "message"),
    [
        ("{not json", "header is not valid JSON"),
        ("[1, 2]", "header must be a JSON object"),
        (header(nrays="five"), "nrays"),
        (header(nrays=1), "nrays"),
        (header(theta=THETA[:3]), "theta"),
        (header(theta=[0.0, 0.1, 0.1, 0.2, 0.3]), "strictly increasing"),
        (header(theta=["a"] * NRAYS), "theta"),
    ],
)
def test_bad_header(tmp_path: Path, head: Any, message: str) -> None:
    path = write(tmp_path / "h.jsonl", [head, pair()])
    with pytest.raises(DataFormatError, match=message) as exc:
        read_laserazos_pairs(path)
    assert exc.value.line == 1 and exc.value.path == str(path)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("{oops", "not valid JSON"),
        ("[1, 2, 3]", "must be a JSON object"),
        (pair(ref=[1.0, 2.0]), "'ref' has 2 ranges"),
        (pair(sens="1 2 3 4 5"), "'sens' must be a list"),
        (pair(ref=[1.0, "x", 3.0, 4.0, 5.0]), r"'ref'\[1\]"),
        (pair(ref=[1.0, True, 3.0, 4.0, 5.0]), r"'ref'\[1\]"),
        (pair(first_guess=[0.0, 0.0]), "'first_guess' must be a pose"),
        (pair(true=[0.0, "0", 0.0]), "'true' must be a pose"),
        (pair(true=None), "'true' must be a pose"),
        (pair(id="seven"), "'id' must be an integer"),
    ],
)
def test_bad_pair_line_names_the_line(tmp_path: Path, bad: Any, message: str) -> None:
    path = write(tmp_path / "p.jsonl", [header(), pair(0), bad, pair(2)])
    with pytest.raises(DataFormatError, match=message) as exc:
        read_laserazos_pairs(path)
    assert exc.value.line == 3


def test_pair_count_must_match_header(tmp_path: Path) -> None:
    path = write(tmp_path / "n.jsonl", [header(n_pairs=3), pair(0), pair(1)])
    with pytest.raises(DataFormatError, match="n_pairs = 3"):
        read_laserazos_pairs(path)


def test_corrupt_compressed_stream(tmp_path: Path) -> None:
    good = bz2.compress((json.dumps(header()) + "\n" + json.dumps(pair()) + "\n").encode())
    (tmp_path / "c.jsonl.bz2").write_bytes(good[: len(good) // 2])
    with pytest.raises(DataFormatError, match="compressed stream is truncated or corrupt"):
        read_laserazos_pairs(tmp_path / "c.jsonl.bz2")


def test_not_utf8(tmp_path: Path) -> None:
    (tmp_path / "b.jsonl").write_bytes(b"\xff\xfe\x00garbage\n")
    with pytest.raises(DataFormatError):
        read_laserazos_pairs(tmp_path / "b.jsonl")
