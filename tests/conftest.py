"""Shared fixtures. Real-data tests use ``shared_data``: they skip with a reason when ../shared/data is absent,
and fail instead when ICPSLAM_REQUIRE_DATA=1 (CI)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from icpslam.data import data_root


@pytest.fixture
def shared_data() -> Path:
    root = data_root()
    if not root.is_dir():
        msg = f"real datasets not found at {root} (set ICPSLAM_DATA)"
        if os.environ.get("ICPSLAM_REQUIRE_DATA") == "1":
            pytest.fail(msg + "; ICPSLAM_REQUIRE_DATA=1 requires them")
        pytest.skip(msg)
    return root


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
