"""Helpers shared by tasks."""

from __future__ import annotations

from pathlib import Path

from hydra.core.hydra_config import HydraConfig


def run_dir() -> Path:
    """The Hydra run dir of this job (the current directory outside Hydra)."""
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:
        return Path.cwd()
