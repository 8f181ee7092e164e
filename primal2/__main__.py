"""``python -m primal2``: the Hydra application (also the ``primal2`` console script)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from primal2.config import register_configs
from primal2.errors import Primal2Error

register_configs()

# An absolute path: a relative one resolves against the calling module, which differs between
# ``python -m primal2`` and the ``primal2`` console script.
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> None:
    from primal2.tasks import run_task

    try:
        run_task(cfg)
    except Primal2Error as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
