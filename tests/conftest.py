"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

from primal2.eval.suites import SHIPPED_MAPS

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture
def movingai_dir() -> Path:
    """The moving.ai benchmark maps that ship in the package (primal2/maps)."""
    return SHIPPED_MAPS
