"""A regular install works: the wheel holds the configs, models and maps the main job reads.

The wheel is installed without its dependencies into a fresh venv outside the checkout; the
dependencies come from the running interpreter's site-packages (a path in a ``.pth`` file, so
that its own ``.pth`` files, the checkout's editable install among them, are not run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str | Path, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HYDRA_FULL_ERROR")}
    proc = subprocess.run(
        [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.mark.slow
def test_the_wheel_runs_the_main_job_from_another_folder(tmp_path):
    dist = tmp_path / "dist"
    _run(
        sys.executable, "-m", "pip", "wheel", ROOT, "--no-deps", "--no-build-isolation",
        "-w", dist, "-q", cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = dist.glob("primal2-*.whl")

    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", venv, cwd=tmp_path)
    python = venv / "bin" / "python"
    purelib = _run(
        python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp_path
    ).stdout.strip()
    (Path(purelib) / "primal2_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(python, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel, cwd=tmp_path)

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = _run(
        python, "-c", "import primal2, primal2.conf; print(primal2.__file__)", cwd=elsewhere
    )
    assert Path(where.stdout.strip()).is_relative_to(venv), where.stdout

    run_dir = elsewhere / "run"
    out = _run(
        python, "-m", "primal2", "env.max_steps=8", f"hydra.run.dir={run_dir}", cwd=elsewhere
    )
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "primal2" and summary["map"] == "warehouse-10-20-10-2-1"
    assert summary["num_agents"] == 256 and summary["steps"] == 8
    assert (run_dir / "episode.mcap").exists()

    # The packaged maps are suite.maps_dir's default.
    listed = _run(
        python, "-m", "primal2", "task=evaluate", "suite=movingai", "suite.maps=[maze-32-32-4]",
        "suite.team_sizes=[4]", "suite.scenarios_per_cell=1", "task.scenarios_only=true",
        f"hydra.run.dir={elsewhere / 'suite'}", cwd=elsewhere,
    )  # fmt: skip
    assert json.loads(listed.stdout.strip().splitlines()[-1])["scenarios"] == 1

    # The PRIMAL model ships too, with the conventions group it selects (conf/conventions).
    primal = _run(
        python, "-m", "primal2", "task=rollout", "planner=primal", "env=maze",
        "env.num_agents=8", "env.max_steps=4", "record.rerun=false",
        f"hydra.run.dir={elsewhere / 'primal'}", cwd=elsewhere,
    )  # fmt: skip
    assert json.loads(primal.stdout.strip().splitlines()[-1])["planner"] == "primal"
