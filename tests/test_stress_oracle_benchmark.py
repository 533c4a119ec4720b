"""benchmarks/stress_oracle.py: each sweep registered from its true pose onto the true map (perfect deskew)."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

from icpslam.slam3d.config import MimSlamConfig

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.slow
def test_from_the_truth_the_regular_preset_stays_within_centimetres(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first second of the regular preset: every match is made (9 after the first sweep) and its optimum lies
    within a few centimetres of the truth (0.012 m median over 100 sweeps of seed 0: benchmarks/results/
    stress_oracle.md); a registration started anywhere but the true pose, or a map placed wrongly, is metres off."""
    monkeypatch.syspath_prepend(str(BENCH))  # the script imports its sibling _machine
    oracle = importlib.import_module("stress_oracle")
    r = oracle.optimum_errors("regular", 0, MimSlamConfig(), sweeps=10)
    assert r["matches"] == 9
    assert r["median_m"] < 0.05 and r["max_m"] < 0.2
