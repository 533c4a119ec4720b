"""Every figure in README.md and docs/ that names a results file says what that file says (see docs_figures.py);
figures that name a quick-start run are checked by test_docs_quickstarts.py after it runs the block."""

from __future__ import annotations

from pathlib import Path

import pytest

from docs_figures import Figure, figures, mismatch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
ALL = [f for p in PAGES for f in figures(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))]


def test_figure_markers_are_found_and_name_known_sources() -> None:
    assert any(f.source.startswith("benchmarks/results/") for f in ALL)
    for f in ALL:
        assert f.source.startswith(("benchmarks/results/", "out/")), f"{f.page}:{f.line}: unknown source {f.source}"
        assert f.source.endswith(".json"), f"{f.page}:{f.line}: figures come from JSON files, not {f.source}"


@pytest.mark.parametrize(
    "fig", [f for f in ALL if f.source.startswith("benchmarks/")], ids=lambda f: f"{f.page}:{f.line}"
)
def test_figure_equals_its_results_file(fig: Figure) -> None:
    assert mismatch(fig, lambda s: ROOT / s) is None, mismatch(fig, lambda s: ROOT / s)


def test_the_checker_catches_a_stale_figure(tmp_path: Path) -> None:
    (tmp_path / "r.json").write_text('{"a": {"b": 0.06049}, "n": 3, "l": [0.5, 0.25]}')
    ok = figures(
        "ATE 0.060<!-- fig: r.json a.b --> m, 3<!-- fig: r.json n --> loops, 0.25<!-- fig: r.json l.1 -->", "p.md"
    )
    assert [mismatch(f, lambda s: tmp_path / s) for f in ok] == [None, None, None]
    assert "no key" in str(mismatch(figures("0.5<!-- fig: r.json l.2 -->", "p.md")[0], lambda s: tmp_path / s))
    stale = figures("ATE 0.071<!-- fig: r.json a.b --> m, 4<!-- fig: r.json n --> loops", "p.md")
    assert all(mismatch(f, lambda s: tmp_path / s) for f in stale)
    assert "no key" in str(mismatch(figures("1<!-- fig: r.json a.c -->", "p.md")[0], lambda s: tmp_path / s))


def test_a_key_with_spaces_is_named_by_its_marker_form(tmp_path: Path) -> None:
    (tmp_path / "r.json").write_text('{"sim": {"urban/MIM_SLAM (3 levels)": {"ate_m": 0.0142}, "a b": 1, "a_b": 2}}')
    text = "0.0142<!-- fig: r.json sim.urban/MIM_SLAM__3_levels_.ate_m -->, 2<!-- fig: r.json sim.a_b -->"
    ok = figures(text, "p.md")
    assert [mismatch(f, lambda s: tmp_path / s) for f in ok] == [None, None]
    # "a b" and "a_b" both read a_b: the exact key wins; a name that matches nothing is no key.
    assert "no key" in str(mismatch(figures("1<!-- fig: r.json sim.x_y -->", "p.md")[0], lambda s: tmp_path / s))


def test_refresh_rewrites_stale_figures_at_their_precision(tmp_path: Path) -> None:
    from docs_figures import refresh

    (tmp_path / "r.json").write_text('{"a": {"b": 0.07149}, "n": 1234, "p": 13.6}')
    text = "ATE 0.060<!-- fig: r.json a.b --> m, 1,000<!-- fig: r.json n --> loops, 12 %<!-- fig: r.json p -->"
    new, changed = refresh(text, lambda s: tmp_path / s)
    assert changed == 3
    assert new == "ATE 0.071<!-- fig: r.json a.b --> m, 1,234<!-- fig: r.json n --> loops, 14 %<!-- fig: r.json p -->"
    assert all(mismatch(f, lambda s: tmp_path / s) is None for f in figures(new, "p.md"))
    assert refresh(new, lambda s: tmp_path / s) == (new, 0)


def test_refresh_keeps_the_dash_of_a_range_and_the_sign_of_a_negative(tmp_path: Path) -> None:
    from docs_figures import refresh

    (tmp_path / "r.json").write_text('{"lo": 0.21, "hi": 0.93, "neg": -0.52}')
    text = "0.17<!-- fig: r.json lo -->-0.89<!-- fig: r.json hi --> m, bias -0.50<!-- fig: r.json neg --> m"
    new, changed = refresh(text, lambda s: tmp_path / s)
    assert changed == 3
    assert new == "0.21<!-- fig: r.json lo -->-0.93<!-- fig: r.json hi --> m, bias -0.52<!-- fig: r.json neg --> m"
