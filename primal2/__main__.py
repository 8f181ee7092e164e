"""``python -m primal2``: the Hydra application (also the ``primal2`` console script)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from primal2.config import to_config
from primal2.errors import Primal2Error
from primal2.resources import conf_dir, conf_path

#: The folder of the configs (the packaged primal2.conf, or a checkout's conf/).
CONF_DIR = str(conf_dir())


# ``pkg://primal2.conf`` or an absolute path: a relative one resolves against the calling module,
# which differs between ``python -m primal2`` and the ``primal2`` console script.
@hydra.main(config_path=conf_path(), config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> None:
    from primal2 import kernels
    from primal2.tasks import run_task

    kernels.announce(sys.stderr)
    try:
        run_task(to_config(cfg))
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


#: What ``python -m primal2`` runs by itself: the shipped PRIMAL2 model on the lifelong warehouse
#: with a few hundred agents.
MAIN_JOB = ["task=rollout", "env=warehouse", "env.num_agents=256", "planner=primal2"]


def with_main_job(argv: list[str], conf_dir: str | Path = CONF_DIR) -> list[str]:
    """``argv`` with :data:`MAIN_JOB` in front when it only adjusts the main job.

    It does when it selects no config group option (``env=...``, ``task=...``, ``+experiment=...``)
    and every ``env.KEY`` it sets is a key of the warehouse world; ``hydra.*`` keys, flags and
    other keys (``planner.shield=pibt``, ``record.rerun=false``) apply to the main job. Any other
    command line starts from the usual defaults (``env=maze``, ``planner=greedy``).
    """
    from dataclasses import fields

    from primal2.env.config import WarehouseEnvConfig

    if "--shell-completion" in argv or "-sc" in argv:
        return argv
    groups = {p.name for p in Path(conf_dir).iterdir() if p.is_dir()}
    warehouse_keys = {f.name for f in fields(WarehouseEnvConfig)}
    for arg in argv:
        if "=" not in arg or arg.startswith("-"):
            continue
        key = arg.split("=", 1)[0].lstrip("+~")
        if key in groups or key.split("/")[0] in groups:
            return argv
        if key.startswith("env.") and key.split(".")[1] not in warehouse_keys:
            return argv
    # Beside the user's overrides, so that argparse sees one run of them (flags such as
    # ``--cfg job`` may come before or after).
    at = next((i for i, a in enumerate(argv) if "=" in a and not a.startswith("-")), len(argv))
    return [*argv[:at], *MAIN_JOB, *argv[at:]]


def main() -> None:
    sys.argv[1:] = with_main_job(sys.argv[1:])
    problem = unknown_option(sys.argv[1:])
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        sys.exit(2)
    app()


if __name__ == "__main__":
    main()
