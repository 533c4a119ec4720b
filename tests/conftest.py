"""Shared fixtures. Real-data tests use ``shared_data``: they skip with a reason when ../shared/data is absent,
and fail instead when ICPSLAM_REQUIRE_DATA=1 (CI)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from icpslam.data import data_root


def skip_unless_required(why: str, what: str) -> None:
    """Skip with ``why``, or fail when ICPSLAM_REQUIRE_DATA=1 (CI), which requires ``what``."""
    if os.environ.get("ICPSLAM_REQUIRE_DATA") == "1":
        pytest.fail(f"{why}; ICPSLAM_REQUIRE_DATA=1 requires {what}")
    pytest.skip(why)


def require_shared_data() -> Path:
    """../shared/data (ICPSLAM_DATA), or skip (fail in CI); for module-scoped fixtures, which cannot take
    :func:`shared_data`."""
    root = data_root()
    if not root.is_dir():
        skip_unless_required(f"real datasets not found at {root} (set ICPSLAM_DATA)", "them")
    return root


@pytest.fixture
def shared_data() -> Path:
    return require_shared_data()


@pytest.fixture
def chromium() -> None:
    """Headless Chromium and chromedriver for the report's browser tests (``make test`` installs them)."""
    from icpslam.report.browser import chromium_available

    why = chromium_available()
    if why is not None:
        skip_unless_required(why, "the browser test to run")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
