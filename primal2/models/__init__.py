"""The trained PRIMAL2 models that ship with the package (see ``primal2/models/README.md``).

``planner.checkpoint`` takes either a path to a ``.pt`` file or the name of a shipped model:

- ``lifelong``: the lifelong model, the default of ``planner=primal2``;
- ``oneshot``: the one-shot model, the default of ``planner=primal2_oneshot``;
- ``primal``: PRIMAL (v1) as a configuration (``observation=primal1``, ``+conventions=none``),
  the default of ``planner=primal``;
- ``free``: the lifelong model fine-tuned without move rules (``conventions=free``), the
  default of ``planner=primal2_free``;
- ``free_a3c``: ``free`` fine-tuned further by A3C under the same rules, the default of
  ``planner=primal2_free_a3c``.
"""

from __future__ import annotations

from pathlib import Path

from primal2.errors import CheckpointError

MODELS_DIR = Path(__file__).resolve().parent

SHIPPED: dict[str, str] = {
    "lifelong": "primal2_lifelong.pt",
    "oneshot": "primal2_oneshot.pt",
    "primal": "primal_lifelong.pt",
    "free": "primal2_free.pt",
    "free_a3c": "primal2_free_a3c.pt",
}


def resolve_checkpoint(name_or_path: str) -> Path:
    """The file of a shipped model's name, or the path as given.

    Raises:
        CheckpointError: a shipped model's file is missing from the installation.
    """
    if name_or_path in SHIPPED:
        path = MODELS_DIR / SHIPPED[name_or_path]
        if not path.is_file():
            raise CheckpointError(
                f"{path}: the shipped {name_or_path!r} model is missing from this installation "
                "(reinstall primal2, or pass planner.checkpoint=PATH.pt)"
            )
        return path
    return Path(name_or_path)
