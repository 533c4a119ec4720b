"""``icpslam report``: the HTML page of each run type, bad input, escaping, no network, the Rerun export, a browser."""

from __future__ import annotations

import base64
import json
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.report import MissingExtraError
from icpslam.report.html import build_report, markdown_html, write_report
from icpslam.report.runs import detect_kind, find_runs


class _Page(HTMLParser):
    """Every element's attributes, the images' sources, the text of headings and table cells."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)

    def images(self) -> list[bytes]:
        out = []
        for tag, a in self.tags:
            if tag == "img":
                src = a.get("src") or ""
                assert src.startswith("data:image/png;base64,"), src[:40]
                out.append(base64.b64decode(src.split(",", 1)[1]))
        return out

    def count(self, tag: str) -> int:
        return sum(1 for t, _ in self.tags if t == tag)


def parse(html: str) -> _Page:
    p = _Page()
    p.feed(html)
    return p


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder of each run type: slam2d and localize2d written by their CLI commands (no ground truth there),
    slam3d and multirobot by the demo's writers (short simulated runs, with ground truth)."""
    from icpslam.datasets.carmen import write_carmen
    from icpslam.demo import DemoConfig, demo_multirobot, demo_slam3d
    from icpslam.sim.laser2d import DiffDriveConfig, laboratory_route, laboratory_world, laser_preset, simulate_run

    root = tmp_path_factory.mktemp("runs")
    log = simulate_run(laboratory_world(), laboratory_route(["S1"]), laser_preset("sick_lms200"),
                       np.random.default_rng(3), robot=DiffDriveConfig(scan_rate=5.0))  # fmt: skip
    clf = write_carmen(root / "lab.clf", log)
    assert main(["slam2d", str(clf), "--out", str(root / "slam2d"), "--quiet"]) == 0
    p0 = log.true_poses()[0]
    code = main(["localize2d", str(clf), "--map", str(root / "slam2d" / "map.yaml"), "--out",
                 str(root / "localize2d"), "--count", "40", "--quiet", "--initial",
                 f"{p0[0] + 0.2},{p0[1] - 0.1},{p0[2] + 0.05}"])  # fmt: skip
    assert code == 0
    cfg = DemoConfig(lidar_length=40.0)
    demo_slam3d(cfg, root / "slam3d", plots=True)
    demo_multirobot(cfg, root / "multirobot", plots=True)
    return root


def _ate_cells(page: _Page) -> list[float]:
    """The ATE RMSE column of the page's 'errors against the ground truth' tables."""
    text = "\n".join(page.text)
    return [float(v) for v in re.findall(r"trajectory[\w.]*\n(?:\d+)\n(?:se3|none)\n([0-9.e+-]+)", text)]


def test_each_run_type_is_recognized(runs: Path) -> None:
    assert {k: detect_kind(runs / k) for k in ("slam2d", "localize2d", "slam3d", "multirobot")} == {
        "slam2d": "slam2d",
        "localize2d": "localize2d",
        "slam3d": "slam3d",
        "multirobot": "multirobot",
    }
    # the parent folder is a set of runs: one section each, in the demo's order
    assert [r.kind for r in find_runs(runs)] == ["slam2d", "localize2d", "multirobot", "slam3d"]


def test_slam2d_report(runs: Path) -> None:
    d = runs / "slam2d"
    page = parse(build_report(d))
    pngs = page.images()
    assert all(p.startswith(b"\x89PNG\r\n\x1a\n") for p in pngs)
    # trajectory, the grid with the trajectory, map.png of the run
    assert len(pngs) >= 3
    text = "\n".join(page.text)
    for heading in ("Trajectories", "Maps", "Loop-closure candidates", "Metrics", "Config used"):
        assert heading in text
    m = json.loads((d / "metrics.json").read_text())
    # the candidate counts of the page add up to the run's metric
    rows = (d / "loop_candidates.csv").read_text().splitlines()[1:]
    assert f"{m['loop_candidates']} candidates in loop_candidates.csv" in text
    assert len(rows) == m["loop_candidates"]
    # the simulated log carries its ground truth (TRUEPOS lines): the run wrote it, and the page scores against it
    assert (d / "ground_truth_tum.txt").is_file()
    assert "errors against the ground truth" in text
    assert _ate_cells(page)[0] == pytest.approx(m["ate_rmse_m"], abs=1e-3)


def test_localize2d_report(runs: Path) -> None:
    page = parse(build_report(runs / "localize2d"))
    text = "\n".join(page.text)
    assert "localization status per scan" in text and "tracking" in text
    assert len(page.images()) >= 2  # trajectory, fitness per scan


def test_slam3d_report_recomputes_the_runs_ate(runs: Path) -> None:
    d = runs / "slam3d"
    page = parse(build_report(d))
    text = "\n".join(page.text)
    assert "map.ply" in text and "frames.csv" not in text.split("Per-scan series")[0][-50:]
    m = json.loads((d / "metrics.json").read_text())
    # the page's ATE is recomputed from trajectory_tum.txt and ground_truth_tum.txt: it must equal the run's own
    ates = _ate_cells(page)
    assert len(ates) == 1
    assert ates[0] == pytest.approx(m["ate_rmse_m"], rel=1e-5)
    assert len(page.images()) >= 5  # trajectory, error, point map, per-frame series, the run's two figures


def test_multirobot_report(runs: Path) -> None:
    d = runs / "multirobot"
    page = parse(build_report(d))
    text = "\n".join(page.text)
    assert "pairs.md" in text and "merged_map.csv" in text
    # both robots' paths against their ground truth, each with its error table row
    assert len(_ate_cells(page)) == 2
    assert page.count("table") >= 4


def test_report_has_no_network_references(runs: Path) -> None:
    html = build_report(runs)
    page = parse(html)
    refs = [a.get("src") or a.get("href") for _, a in page.tags if "src" in a or "href" in a]
    assert refs and all(r is not None and (r.startswith("data:") or r.startswith("#")) for r in refs)
    assert page.count("script") == 0 and page.count("link") == 0
    assert "http://" not in html and "https://" not in html


def test_cli_writes_the_report(runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r" / "page.html"
    assert main(["report", str(runs / "slam3d"), "--out", str(out)]) == 0
    assert out.is_file() and out.read_text().startswith("<!DOCTYPE html>")
    assert "page.html" in capsys.readouterr().out
    assert not list(out.parent.glob(".*.tmp"))  # atomic: no temporary left behind
    # default: RUN_DIR/report.html
    assert main(["report", str(runs / "localize2d")]) == 0
    assert (runs / "localize2d" / "report.html").is_file()


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(DataNotFoundError, match="no such run folder"):
        build_report(tmp_path / "missing")
    assert main(["report", str(tmp_path / "missing")]) == 1
    assert "no such run folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    (empty / "notes.txt").write_text("nothing here\n")
    with pytest.raises(InputError, match="no recognizable run outputs"):
        build_report(empty)
    assert main(["report", str(empty)]) == 1
    assert "no recognizable run outputs" in capsys.readouterr().err
    assert not (empty / "report.html").exists()
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert main(["report", str(a_file)]) == 1
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.json").write_text('{\n  "ate_rmse_m": 0.1,\n  oops\n}\n')
    with pytest.raises(DataFormatError) as info:
        build_report(bad)
    assert info.value.line == 3 and info.value.path.endswith("metrics.json")
    assert main(["report", str(bad)]) == 1
    assert not (bad / "report.html").exists()
    # a malformed product: which file, which line
    loc = tmp_path / "loc"
    loc.mkdir()
    (loc / "status.txt").write_text("# scan stamp status fitness\n0 0.0 tracking 0.9\n1 zero tracking 0.8\n")
    with pytest.raises(DataFormatError, match=r"status.txt:3: expected"):
        build_report(loc)
    (loc / "status.txt").unlink()
    (loc / "trajectory_tum.txt").write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 nan 0 0 0 1\n")
    with pytest.raises(DataFormatError, match=r"trajectory_tum.txt:2"):
        build_report(loc)


def test_every_string_is_escaped(tmp_path: Path) -> None:
    d = tmp_path / "run <b>x"
    d.mkdir()
    evil = "<script>alert(1)</script>"
    (d / "config.yaml").write_text(f"Foo:\n  name: '{evil}'\n")
    (d / "metrics.json").write_text(json.dumps({f"key{evil}": evil, "n": 3}))
    (d / "notes.md").write_text(f"# title {evil}\n\n| a | b |\n|---|---|\n| {evil} | <img src=x onerror=alert(2)> |\n")
    (d / "log.txt").write_text(f"line {evil}\n")
    html = build_report(d)
    assert "<script" not in html and "<img src=x" not in html and "<b>x" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "run &lt;b&gt;x" in html
    assert parse(html).count("script") == 0


def test_markdown_tables_and_headings() -> None:
    page = parse(markdown_html("### Table I\n\n| m | e (m) |\n|---|---:|\n| plicp | 0.1 |\n| p2p | 0.2 |\n\nnote\n"))
    assert page.count("table") == 1 and page.count("tr") == 3 and page.count("h4") == 1 and page.count("p") == 1
    assert [t for t in page.text if t.strip()] == ["Table I", "m", "e (m)", "plicp", "0.1", "p2p", "0.2", "note"]


def test_rerun_export(runs: Path, tmp_path: Path) -> None:
    from icpslam.report.rerun_export import export_rerun

    path, entities = export_rerun(runs / "slam3d", tmp_path / "run.rrd")
    assert path.is_file() and path.stat().st_size > 10_000
    assert {"slam3d/map/map", "slam3d/trajectory/estimate", "slam3d/trajectory/ground_truth"} <= set(entities)
    m = json.loads((runs / "slam3d" / "metrics.json").read_text())
    assert ("slam3d/trajectory/loops" in entities) == (m["loop_closures"] > 0)
    blob = path.read_bytes()
    assert all(e.encode() in blob for e in entities)  # every entity made it into the file
    # the CLI writes both the recording and the page
    rrd = tmp_path / "all.rrd"
    assert main(["report", str(runs), "--rerun", str(rrd), "--out", str(tmp_path / "all.html")]) == 0
    assert rrd.is_file() and (tmp_path / "all.html").is_file()
    blob = rrd.read_bytes()
    assert b"slam2d/map/map" in blob  # the occupancy grid's occupied cells
    # the lab route returns to its start: the 2D run closes loops, exported as segments
    assert json.loads((runs / "slam2d" / "metrics.json").read_text())["loop_closures_accepted"] > 0
    assert b"slam2d/trajectory/loops" in blob


def test_rerun_missing_extra(runs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    from icpslam.report.rerun_export import export_rerun

    monkeypatch.setitem(sys.modules, "rerun", None)  # what an environment without rerun-sdk gives
    with pytest.raises(MissingExtraError, match=r"pip install 'icpslam\[rerun\]'"):
        export_rerun(runs / "slam3d", tmp_path / "x.rrd")
    out = tmp_path / "page.html"
    assert main(["report", str(runs / "slam3d"), "--rerun", str(tmp_path / "x.rrd"), "--out", str(out)]) == 1
    assert "icpslam[rerun]" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not out.exists()


# ------------------------------------------------------------------------------------------------- a browser


def test_report_renders_in_chromium(chromium: None, runs: Path, tmp_path: Path) -> None:
    from icpslam.report.browser import check_in_browser

    report = write_report(runs, tmp_path / "report.html")
    page = parse(report.read_text())
    check = check_in_browser(report, tmp_path / "report.png")
    assert check.images == len(page.images()) >= 10
    assert check.broken == [] and all(w > 0 for w in check.image_widths)
    assert check.tables == page.count("table") >= 10
    assert [s.split(":")[0] for s in check.sections] == [
        "2D laser SLAM",
        "2D localization in a saved map",
        "Multi-robot map alignment and merging",
        "3D LiDAR SLAM (MIM_SLAM)",
    ]
    assert check.external == [] and check.resources == []
    assert check.screenshot is not None and check.screenshot.read_bytes().startswith(b"\x89PNG")
    assert check.screenshot.stat().st_size > 50_000  # a rendered page, not a blank one
