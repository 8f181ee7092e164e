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


def unknown_option(argv: list[str], conf_dir: str | Path = CONF_DIR) -> str | None:
    """A one-line message for a ``group=option`` argument whose option does not exist (each of
    a multirun's comma-separated options is checked), or None."""
    conf = Path(conf_dir)
    for arg in argv:
        arg = arg.lstrip("+")
        if arg.startswith(("-", "~", "hydra")) or "=" not in arg:
            continue
        group, value = arg.split("=", 1)
        if "." in group or "@" in group or "/" in group or not (conf / group).is_dir():
            continue
        options = sorted(p.stem for p in (conf / group).glob("*.yaml"))
        for opt in value.split(","):
            opt = opt.strip()
            if opt and opt not in options and not opt.startswith(("choice(", "range(", "glob(")):
                return f"unknown {group} {opt!r} in {arg!r}; known: {', '.join(options)}"
    return None


#: What ``python -m primal2`` runs with no overrides (only ``hydra.*`` keys or flags): the
#: shipped PRIMAL2 model on the lifelong warehouse with a few hundred agents.
MAIN_JOB = ["task=rollout", "env=warehouse", "env.num_agents=256", "planner=primal2"]


def with_main_job(argv: list[str]) -> list[str]:
    """``argv`` with :data:`MAIN_JOB` in front when it holds no config override of its own."""
    own = [a for a in argv if "=" in a and not a.lstrip("+~").startswith("hydra")]
    return argv if own else [*MAIN_JOB, *argv]


def main() -> None:
    sys.argv[1:] = with_main_job(sys.argv[1:])
    problem = unknown_option(sys.argv[1:])
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
    app()


if __name__ == "__main__":
    main()
