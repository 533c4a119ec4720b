"""``icpslam report RUN_DIR``: a run folder (or the demo's ``out/``) as one self-contained HTML page.

Per run (:mod:`icpslam.report.runs` finds them): the trajectories against ground truth (and odometry) from above
with the accepted loop closures, the position error against time and its statistics, the maps (occupancy grids
with the trajectory over them, PLY point maps seen from above, merged landmark maps), the loop-closure candidates
(counts by outcome and the candidates themselves), the per-frame / per-scan series a run logs (localization
fitness, front-end fitness and time per frame), every metric, the markdown tables the run wrote, its PNG figures,
the config used and the log. Every figure is a PNG drawn by matplotlib and inlined as base64; there are no
scripts, no style sheets or fonts from elsewhere and no links out, so the page needs no network. Every string put
into the page is escaped.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from icpslam import __version__
from icpslam.errors import DataFormatError
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.outputs import check_output_file, write_text
from icpslam.report.runs import (
    RunFolder,
    TrackedTrajectory,
    find_runs,
    grid_maps,
    landmark_maps,
    loop_edges,
    loop_reason,
    loop_status,
    match_stamps,
    point_maps,
    read_csv,
    trajectories,
)
from icpslam.viz.figures import pyplot

MAX_TABLE_ROWS = 40  # rows of a long CSV shown in the page (the file holds them all)
MAX_LOG_LINES = 400
MAX_MAP_POINTS = 150_000  # points drawn of a point map (every k-th)

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0 auto;max-width:1180px;padding:1em 2em;
color:#1d2327;background:#fff}
h1{border-bottom:3px solid #2c5d8f;padding-bottom:.3em}h2{color:#2c5d8f;border-bottom:1px solid #ccd;margin-top:2em}
h3{margin-top:1.4em}table{border-collapse:collapse;margin:.6em 0 1em;font-size:.9em}
th,td{border:1px solid #ccd;padding:.25em .6em;text-align:left;vertical-align:top}th{background:#eef2f7}
td.num{text-align:right;font-variant-numeric:tabular-nums}img{max-width:100%;height:auto;border:1px solid #eee}
.figs{display:flex;flex-wrap:wrap;gap:1em}.figs figure{margin:0;flex:1 1 480px}figcaption{font-size:.85em;color:#555}
pre{background:#f6f8fa;padding:.8em;overflow:auto;max-height:40em;font-size:.8em}.meta{color:#555;font-size:.9em}
.tw{overflow-x:auto;max-width:100%}nav ul{columns:2}details{margin:.6em 0}summary{cursor:pointer;font-weight:600}
"""


def esc(value: object) -> str:
    """``value`` as text safe inside HTML elements and attribute values."""
    return html.escape(str(value), quote=True)


def fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.6g}"
    if isinstance(value, list):
        return ", ".join(fmt(v) for v in value)
    return str(value)


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], caption: str | None = None) -> str:
    def cell(v: Any) -> str:
        num = isinstance(v, (int, float)) and not isinstance(v, bool)
        return f'<td class="num">{esc(fmt(v))}</td>' if num else f"<td>{esc(fmt(v))}</td>"

    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return f'<div class="tw"><table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'


def image(png: bytes, alt: str, caption: str | None = None) -> str:
    src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{src}" alt="{esc(alt)}">{cap}</figure>'


def figure_png(fig: Any, dpi: int = 100) -> bytes:
    """A matplotlib figure as PNG bytes (and closed)."""
    plt = pyplot()
    try:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
        return buf.getvalue()
    finally:
        plt.close(fig)


def markdown_html(text: str) -> str:
    """The pipe tables, headings and paragraphs of a markdown file the runs write (nothing else is needed)."""
    out: list[str] = []
    block: list[list[str]] = []

    def flush() -> None:
        if block:
            rows = [r for r in block if not all(re.fullmatch(r":?-{3,}:?", c.strip()) for c in r if c.strip())]
            if rows:
                out.append(table(rows[0], [r + [""] * (len(rows[0]) - len(r)) for r in rows[1:]]))
            block.clear()

    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|"):
            block.append([c.strip().replace("`", "") for c in s.strip("|").split("|")])
            continue
        flush()
        if not s:
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", s)
        if m:
            out.append(f"<h4>{esc(m.group(2).replace('`', ''))}</h4>")
        else:
            out.append(f"<p>{esc(s.replace('`', ''))}</p>")
    flush()
    return "\n".join(out)


# ----------------------------------------------------------------------------------------------- figures


def _path(ax: Any, positions: Any, *style: Any, **kw: Any) -> None:
    """Draw positions (N, >= 2) from above."""
    ax.plot(positions[:, 0], positions[:, 1], *style, **kw)


def _trajectory_figure(run: RunFolder, tt: TrackedTrajectory) -> tuple[bytes, dict[str, Any] | None]:
    """Top view of estimate, ground truth, odometry and loop edges; returns (PNG, ATE statistics or None)."""
    plt = pyplot()
    est = tt.estimate
    T = np.eye(4)
    stats = None
    i_est, i_gt = tt.pairs()
    if tt.truth is not None and i_est.size >= 2:
        ate = absolute_trajectory_error(tt.truth.poses[i_gt], est.poses[i_est], tt.alignment)  # type: ignore[arg-type]
        T = ate.T_gt_est
        stats = {"ate": ate, "i_est": i_est, "i_gt": i_gt}
    P = (T[:3, :3] @ est.positions.T).T + T[:3, 3]
    fig, ax = plt.subplots(figsize=(7.5, 6))
    if tt.truth is not None:
        _path(ax, tt.truth.positions, "k-", lw=1.6, label="ground truth")
    if tt.odometry is not None:
        _path(ax, tt.odometry.positions, "-", color="tab:orange", lw=0.9, label="wheel odometry")
    _path(ax, P, "-", color="tab:blue", lw=1.1, label="estimate")
    edges = loop_edges(run, est)
    for k, (a, b) in enumerate(edges):
        a2, b2 = T[:3, :3] @ a + T[:3, 3], T[:3, :3] @ b + T[:3, 3]
        ax.plot([a2[0], b2[0]], [a2[1], b2[1]], "g-", lw=0.8, label="loop closures" if k == 0 else None)
    ax.plot(P[:1, 0], P[:1, 1], "o", color="tab:blue", ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    how = {"se3": "rigidly aligned to the ground truth (ATE)", "none": "as estimated, no alignment"}
    loops = f", {len(edges)} loop closures" if run.file("loop_candidates.csv").is_file() else ""
    frame = how.get(tt.alignment, tt.alignment) if tt.truth is not None else "as estimated"
    ax.set_title(f"{tt.path.name}: {frame}{loops}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return figure_png(fig), stats


def _error_figure(tt: TrackedTrajectory, stats: dict[str, Any]) -> bytes:
    plt = pyplot()
    ate = stats["ate"]
    est = tt.estimate
    t = est.stamps[stats["i_est"]] if est.stamps is not None else stats["i_est"].astype(float)
    t = t - t[0]
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    ax.plot(t, ate.errors_m, "-", color="tab:blue", lw=1.0, label="estimate")
    if tt.odometry is not None and tt.truth is not None:
        j_odo, j_gt = match_stamps(tt.odometry, tt.truth)
        if j_odo.size >= 2:
            odo = absolute_trajectory_error(tt.truth.poses[j_gt], tt.odometry.poses[j_odo], tt.alignment)  # type: ignore[arg-type]
            to = tt.odometry.stamps[j_odo] if tt.odometry.stamps is not None else j_odo.astype(float)
            ax.plot(to - to[0], odo.errors_m, "-", color="tab:orange", lw=0.9, label="wheel odometry")
            ax.set_yscale("log")
    ax.set_xlabel("time since the first pose (s)" if est.stamps is not None else "pose")
    ax.set_ylabel("position error (m)")
    ax.set_title(f"{tt.path.name}: position error against time (RMSE {ate.rmse_m:.4g} m)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    return figure_png(fig)


def _grid_figure(path: Path, m: Any, tracks: list[TrackedTrajectory]) -> bytes:
    plt = pyplot()
    c = m.classes
    img = np.full(c.shape, 0.75)
    img[c == 0] = 1.0
    img[c == 100] = 0.0
    ox, oy, _ = m.origin
    res = m.resolution
    extent = (ox, ox + c.shape[1] * res, oy, oy + c.shape[0] * res)
    fig, ax = plt.subplots(figsize=(8, 8 * c.shape[0] / max(c.shape[1], 1) + 0.6))
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent, interpolation="nearest")
    for tt in tracks:
        if tt.truth is not None:
            _path(ax, tt.truth.positions, "-", color="tab:green", lw=0.9, label=f"ground truth ({tt.path.name})")
        _path(ax, tt.estimate.positions, "-", color="tab:red", lw=0.8, label=f"{tt.path.name}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    occ = int(np.count_nonzero(c == 100))
    ax.set_title(f"{path.name}: {c.shape[1]} x {c.shape[0]} cells of {res:g} m, {occ} occupied", fontsize=9)
    if tracks:
        ax.legend(loc="best", fontsize=7)
    return figure_png(fig, dpi=110)


def _point_map_figure(path: Path, P: Any, tracks: list[TrackedTrajectory]) -> bytes:
    plt = pyplot()
    step = max(1, math.ceil(P.shape[0] / MAX_MAP_POINTS))
    Q = P[::step]
    fig, ax = plt.subplots(figsize=(8, 7))
    lo, hi = np.percentile(Q[:, 2], [2, 98]) if Q.shape[0] else (0.0, 1.0)
    sc = ax.scatter(Q[:, 0], Q[:, 1], c=Q[:, 2], s=0.8, cmap="viridis", vmin=lo, vmax=hi, linewidths=0)
    fig.colorbar(sc, ax=ax, label="z (m)", shrink=0.8)
    for tt in tracks:
        _path(ax, tt.estimate.positions, "r-", lw=1.0, label=tt.path.name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{path.name}: {P.shape[0]} points from above" + (f" (every {step}th drawn)" if step > 1 else ""), fontsize=9
    )
    if tracks:
        ax.legend(loc="best", fontsize=8)
    return figure_png(fig, dpi=110)


def _landmark_figure(maps: dict[str, Any]) -> bytes:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(maps), figsize=(4.5 * len(maps), 4.5), squeeze=False)
    for ax, (k, L) in zip(axes[0], maps.items(), strict=True):
        ax.scatter(L[:, 0], L[:, 1], s=12, c="tab:red")
        ax.set_title(f"merged with frames from {k}: {L.shape[0]} landmarks", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("y (m), reference robot's frame")
    return figure_png(fig)


def _series_figure(x: Any, ys: list[tuple[str, Any]], xlabel: str, title: str) -> bytes:
    plt = pyplot()
    fig, axes = plt.subplots(len(ys), 1, figsize=(7.5, 2.4 * len(ys)), sharex=True, squeeze=False)
    for ax, (label, y) in zip(axes[:, 0], ys, strict=True):
        ax.plot(x, y, "-", lw=0.9)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(xlabel)
    axes[0, 0].set_title(title, fontsize=9)
    return figure_png(fig)


# ----------------------------------------------------------------------------------------------- sections


def _floats(rows: list[dict[str, str]], key: str) -> Any:
    vals = []
    for r in rows:
        try:
            vals.append(float(r.get(key) or "nan"))
        except ValueError:
            vals.append(float("nan"))
    return np.asarray(vals)


def _trajectory_section(run: RunFolder, tracks: list[TrackedTrajectory]) -> list[str]:
    parts: list[str] = []
    rows = []
    for tt in tracks:
        png, stats = _trajectory_figure(run, tt)
        figs = [image(png, f"trajectory {tt.path.name} from above", f"{tt.path.name} against the ground truth")]
        if stats is not None:
            figs.append(image(_error_figure(tt, stats), f"position error of {tt.path.name} against time"))
            a = stats["ate"]
            rows.append(
                [
                    tt.path.name,
                    a.translation.n,
                    tt.alignment,
                    a.rmse_m,
                    a.translation.mean,
                    a.translation.max,
                    float(np.degrees(a.rotation_rad.rmse)),
                ]
            )
        parts.append('<div class="figs">' + "".join(figs) + "</div>")
    if rows:
        parts.append(
            table(
                [
                    "trajectory",
                    "poses paired",
                    "alignment",
                    "ATE RMSE (m)",
                    "mean (m)",
                    "max (m)",
                    "rotation RMSE (deg)",
                ],
                rows,
                "errors against the ground truth",
            )
        )
    return ["<h3>Trajectories</h3>", *parts] if parts else []


def _map_section(run: RunFolder, tracks: list[TrackedTrajectory]) -> list[str]:
    figs = []
    for path, m in grid_maps(run):
        figs.append(image(_grid_figure(path, m, tracks), f"occupancy grid {path.name}", f"{path.name} (map_server)"))
    for path, P in point_maps(run):
        figs.append(image(_point_map_figure(path, P, tracks), f"point map {path.name} from above", path.name))
    lm = landmark_maps(run)
    if lm:
        figs.append(image(_landmark_figure(lm), "merged landmark maps", "merged_map.csv"))
    return ["<h3>Maps</h3>", '<div class="figs">' + "".join(figs) + "</div>"] if figs else []


def _loop_section(run: RunFolder) -> list[str]:
    path = run.file("loop_candidates.csv")
    rows = read_csv(path)
    if not path.is_file():
        return []
    counts = Counter((loop_status(r), loop_reason(r)) for r in rows)
    parts = ["<h3>Loop-closure candidates</h3>"]
    parts.append(
        table(
            ["outcome", "gate / reason", "candidates"],
            [[s, g or "-", n] for (s, g), n in sorted(counts.items())],
            f"{len(rows)} candidates in {path.name}",
        )
    )
    if rows:
        cols = list(rows[0])
        shown = rows[:MAX_TABLE_ROWS]
        note = f"the first {len(shown)} of {len(rows)}" if len(rows) > len(shown) else f"all {len(rows)}"
        parts.append(
            f"<details><summary>{esc(note)} candidates</summary>"
            + table(cols, [[r.get(c, "") for c in cols] for r in shown])
            + "</details>"
        )
    return parts


def _series_section(run: RunFolder) -> list[str]:
    figs = []
    status = run.file("status.txt")
    if status.is_file():
        t, fit, st = [], [], []
        for i, line in enumerate(status.read_text().splitlines(), 1):
            s = line.split()
            if not s or s[0].startswith("#"):
                continue
            try:
                t.append(float(s[1]))
                fit.append(float(s[3]))
            except (IndexError, ValueError):
                raise DataFormatError(status, i, "expected: scan stamp status fitness (numbers)") from None
            st.append(s[2])
        if t:
            tt = np.asarray(t) - t[0]
            figs.append(
                image(
                    _series_figure(tt, [("scan-to-map fitness", fit)], "time (s)", "localization: fitness per scan"),
                    "localization fitness per scan",
                )
            )
            figs.append(table(["status", "scans"], sorted(Counter(st).items()), "localization status per scan"))
    frames = read_csv(run.file("frames.csv"))
    if frames:
        used = [r for r in frames if not r.get("skipped")]
        x = _floats(used, "stamp")
        x = x - x[0] if x.size else x
        figs.append(
            image(
                _series_figure(
                    x,
                    [
                        ("front-end fitness (m^2)", _floats(used, "fitness_score_m2")),
                        ("correspondence threshold (m)", _floats(used, "threshold_m")),
                        ("time per frame (ms)", _floats(used, "total_ms")),
                    ],
                    "time (s)",
                    f"per frame ({len(used)} processed, {len(frames) - len(used)} skipped)",
                ),
                "per-frame series",
            )
        )
    return ["<h3>Per-scan series</h3>", '<div class="figs">' + "".join(figs) + "</div>"] if figs else []


def _files_section(run: RunFolder) -> list[str]:
    parts = []
    for md in sorted(run.path.glob("*.md")):
        parts.append(f"<h3>{esc(md.name)}</h3>" + markdown_html(md.read_text()))
    pngs = sorted(run.path.glob("*.png"))
    if pngs:
        figs = "".join(image(p.read_bytes(), f"figure {p.name}", p.name) for p in pngs)
        parts.append('<h3>Figures written by the run</h3><div class="figs">' + figs + "</div>")
    return parts


def _metrics_section(run: RunFolder) -> list[str]:
    if not run.metrics:
        return []
    rows = [[k, v] for k, v in sorted(run.metrics.items())]
    return ["<h3>Metrics</h3>", table(["metric (unit in the name)", "value"], rows, "metrics.json")]


def _text_section(run: RunFolder) -> list[str]:
    parts = []
    if run.config_text is not None:
        parts.append(
            f"<h3>Config used</h3><details><summary>config.yaml</summary><pre>{esc(run.config_text)}</pre></details>"
        )
    log = run.file("log.txt")
    if log.is_file():
        lines = log.read_text(errors="replace").splitlines()
        shown = lines[-MAX_LOG_LINES:]
        note = f"log.txt: the last {len(shown)} of {len(lines)} lines" if len(lines) > len(shown) else "log.txt"
        parts.append(f"<details><summary>{esc(note)}</summary><pre>{esc(chr(10).join(shown))}</pre></details>")
    return parts


def run_section(run: RunFolder, index: int, root: Path) -> str:
    rel = run.path.relative_to(root) if run.path != root else Path(run.path.resolve().name)
    parts = [
        f'<section id="run-{index}">',
        f"<h2>{esc(run.title)}: {esc(rel)}</h2>",
        f'<p class="meta">folder {esc(run.path)}, kind {esc(run.kind)}</p>',
    ]
    tracks = trajectories(run)
    parts += _trajectory_section(run, tracks)
    parts += _map_section(run, tracks)
    parts += _loop_section(run)
    parts += _series_section(run)
    parts += _files_section(run)
    parts += _metrics_section(run)
    parts += _text_section(run)
    parts.append("</section>")
    return "\n".join(parts)


def build_report(root: str | Path, title: str | None = None) -> str:
    """The HTML page of every run in ``root`` (see the module docstring)."""
    r = Path(root)
    runs = find_runs(r)
    name = title or f"icpslam report: {r.resolve().name}"
    sections = [run_section(run, i, r) for i, run in enumerate(runs)]
    nav = "".join(
        f'<li><a href="#run-{i}">{esc(run.title)}: {esc(run.path.name)}</a></li>' for i, run in enumerate(runs)
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(name)}</title><style>{_CSS}</style></head><body>\n"
        f'<h1>{esc(name)}</h1><p class="meta">icpslam {esc(__version__)}, {len(runs)} run(s) in {esc(r)}</p>'
        f"<nav><ul>{nav}</ul></nav>\n" + "\n".join(sections) + "\n</body></html>\n"
    )


def write_report(root: str | Path, out: str | Path | None = None, title: str | None = None) -> Path:
    """Build the report of ``root`` and write it atomically to ``out`` (default ``root/report.html``)."""
    target = Path(out) if out is not None else Path(root) / "report.html"
    check_output_file(target)  # before the work: a report that cannot be written is not built
    return write_text(target, build_report(root, title))
