"""Where the files that ship with primal2 are, in a checkout and in an installed wheel.

The Hydra configs live in the checkout's top-level ``conf/`` folder, which installs as the
``primal2.conf`` package (setup.py maps it); the models and the moving.ai maps are package data
(``primal2/models``, ``primal2/maps``).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

#: Hydra's name of the packaged configs.
CONF_PACKAGE = "pkg://primal2.conf"


def _packaged_conf() -> Path | None:
    spec = importlib.util.find_spec("primal2.conf")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def conf_dir() -> Path:
    """The folder of the Hydra configs (``config.yaml`` and the group folders).

    The ``primal2.conf`` package where it is installed (a wheel, or an editable install made
    with this setup.py), else the ``conf/`` folder beside the package in a source checkout (run
    from the checkout, or an editable install made before the configs were packaged).
    """
    return _packaged_conf() or Path(__file__).resolve().parent.parent / "conf"


def conf_path() -> str:
    """Hydra's ``config_path`` for :func:`conf_dir`: ``pkg://primal2.conf`` where the package is
    installed, else the checkout folder's absolute path."""
    return CONF_PACKAGE if _packaged_conf() is not None else str(conf_dir())
