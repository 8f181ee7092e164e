"""The ``primal2`` console script (``pip install -e .``) equals ``python -m primal2``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf


def console_script() -> str:
    beside = Path(sys.executable).with_name("primal2")
    found = str(beside) if beside.exists() else shutil.which("primal2")
    if found is None:
        pytest.skip("the primal2 console script is not installed (pip install -e .)")
    return found


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [console_script(), *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_help_lists_the_config_groups(tmp_path):
    out = run("--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "== Configuration groups ==" in out.stdout
    groups = dict(line.split(": ", 1) for line in out.stdout.splitlines() if ": " in line)
    assert {"maze", "movingai", "warehouse"} <= set(groups["env"].split(", "))
    assert {"rollout", "export"} <= set(groups["task"].split(", "))


def test_cfg_job_prints_the_same_config_as_python_m(tmp_path):
    out = run("--cfg", "job", "env=warehouse", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    cfg = OmegaConf.create(out.stdout)
    assert cfg.env.kind == "warehouse" and cfg.task.name == "rollout"
    ref = subprocess.run(
        [sys.executable, "-m", "primal2", "--cfg", "job", "env=warehouse"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert ref.returncode == 0 and ref.stdout == out.stdout


@pytest.mark.slow
def test_a_rollout_through_the_console_script(tmp_path):
    out = run(
        "env.size=10",
        "env.num_agents=4",
        "env.max_steps=6",
        f"hydra.run.dir={tmp_path}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 6 and Path(summary["episode"]).exists()


def test_a_bad_key_is_one_line_naming_it(tmp_path):
    out = run("env.densty=0.5", cwd=tmp_path)
    assert out.returncode != 0
    assert "densty" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completion_completes_groups_and_keys(tmp_path):
    script = console_script()
    install = run("--shell-completion", "install=bash", cwd=tmp_path)
    assert install.returncode == 0, install.stderr
    assert "-F hydra_bash_completion primal2" in install.stdout
    # Install the completion in a bash, then ask it as the shell would on <TAB>.
    probe = (
        f'PATH="{Path(script).parent}:$PATH"; eval "$(primal2 --shell-completion install=bash)"; '
        'complete -p primal2; for line in "primal2 env=" "primal2 env.corr" "primal2 task=ex"; do '
        'COMP_LINE="$line"; COMP_POINT=${#line}; COMP_WORDS=($line); '
        "COMP_CWORD=$((${#COMP_WORDS[@]} - 1)); hydra_bash_completion; "
        'echo "${COMPREPLY[*]}"; done'
    )
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("complete ")
    assert {"env=maze", "env=movingai", "env=warehouse"} <= set(lines[1].split())
    assert "env.corridor_length=" in lines[2].split()
    assert lines[3].split() == ["task=export"]
