"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"
SHARED_MOVINGAI = ROOT.parent / "shared" / "movingai"


@pytest.fixture
def movingai_dir() -> Path:
    """The shared moving.ai benchmark maps; tests using them skip when the folder is absent."""
    if not SHARED_MOVINGAI.is_dir():
        pytest.skip("../shared/movingai is not present")
    return SHARED_MOVINGAI
