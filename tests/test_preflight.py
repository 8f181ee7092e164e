"""A training run checks its budgets and its run dir before it writes anything."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.config import TINY_TRAINING, compose_config

from primal2.config import Config
from primal2.errors import ConfigError, Primal2Error
from primal2.learn.a3c import train_a3c
from primal2.learn.preflight import training_outputs
from primal2.learn.session import TrainingSession
from primal2.learn.training_log import read_metrics
from primal2.policy.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    *TINY_TRAINING,
    "learner.worlds.size_range=[10,12]",
    "learner.worlds.team_range=[4,4]",
    "learner.rl_steps=8",
    "learner.il_steps=8",
    "expert=greedy",
    "ray.enabled=false",
]


def compose_cfg(*overrides: str) -> Config:
    return compose_config("task=train", *TINY, *overrides)


def snapshot(root: Path) -> dict[str, tuple[int, str]]:
    """Every file under ``root``: its modification time (ns) and content hash."""
    return {
        str(p.relative_to(root)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def trained_run(run: Path, episodes: int = 2) -> Path:
    """A finished tiny run in ``run`` (checkpoints, metrics.jsonl), with the ``.hydra/`` files a
    command-line run leaves."""
    cfg = compose_cfg(f"learner.max_episodes={episodes}", "learner.log_every=1")
    session = TrainingSession(cfg, run)
    train_a3c(cfg, session)
    session.finish(plot=False)
    (run / ".hydra").mkdir()
    (run / ".hydra" / "config.yaml").write_text("learner:\n  name: a3c\n")
    (run / ".hydra" / "overrides.yaml").write_text("- +experiment=primal2\n")
    return run


def primal2_cli(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run(
        [sys.executable, "-m", "primal2", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


# ---------------------------------------------------------------------- a run dir that holds a run
def test_a_fresh_run_refuses_a_run_dir_with_checkpoints_and_touches_nothing(tmp_path):
    run = trained_run(tmp_path / "run")
    before = snapshot(run)
    assert "checkpoints/final.pt" in before and "metrics.jsonl" in before
    with pytest.raises(ConfigError) as e:
        TrainingSession(compose_cfg("learner.max_episodes=4"), run)
    msg = str(e.value)
    assert "learner.resume=true" in msg and "hydra.run.dir" in msg and "learner.overwrite" in msg
    assert "checkpoints/final.pt" in msg
    assert snapshot(run) == before


def test_a_metrics_log_alone_is_an_earlier_run_too(tmp_path):
    (tmp_path / "metrics.jsonl").write_text('{"episode": 3, "kind": "rl", "time": 1.0}\n')
    with pytest.raises(ConfigError, match=r"metrics\.jsonl"):
        TrainingSession(compose_cfg(), tmp_path)
    assert training_outputs(tmp_path) == [tmp_path / "metrics.jsonl"]


def test_overwrite_deletes_the_earlier_run_and_starts_afresh(tmp_path):
    run = trained_run(tmp_path / "run", episodes=3)
    cfg = compose_cfg("learner.overwrite=true", "learner.max_episodes=1", "learner.log_every=1")
    session = TrainingSession(cfg, run)
    assert session.episode == 0
    train_a3c(cfg, session)
    session.finish(plot=False)
    assert load_checkpoint(run / "checkpoints" / "final.pt").episode == 1
    assert max(r["episode"] for r in read_metrics(run / "metrics.jsonl")) == 1
    assert (run / ".hydra" / "config.yaml").exists()  # not a training output


def test_resume_and_overwrite_together_are_rejected():
    with pytest.raises(ConfigError, match=r"learner\.resume=true and learner\.overwrite=true"):
        compose_cfg("learner.resume=true", "learner.overwrite=true")


def test_resume_still_continues_the_run(tmp_path):
    run = trained_run(tmp_path / "run")
    assert TrainingSession(compose_cfg("learner.resume=true"), run).episode == 2


def test_cli_refuses_before_hydra_writes_into_the_run_dir(tmp_path):
    run = trained_run(tmp_path / "run")
    before = snapshot(run)
    out = primal2_cli(ROOT, "task=train", *TINY, f"hydra.run.dir={run}", "learner.max_episodes=4")
    one_line_error(out, str(run), "learner.resume=true", "hydra.run.dir", "learner.overwrite=true")
    assert snapshot(run) == before  # .hydra/ and the log included


# ---------------------------------------------------------------------- impossible budgets
@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("learner.max_episodes=0", "learner.max_episodes=0"),
        ("learner.max_minutes=-1", "learner.max_minutes=-1"),
    ],
)
def test_cli_rejects_an_impossible_budget_and_writes_nothing(tmp_path, override, key):
    run = tmp_path / "run"
    out = primal2_cli(tmp_path, "+experiment=primal2", override, f"hydra.run.dir={run}")
    one_line_error(out, key)
    assert not run.exists()


@pytest.mark.parametrize(
    ("learner", "override"),
    [
        ("a3c", "learner.max_episodes=-5"),
        ("a3c", "learner.max_minutes=0"),
        ("a3c", "learner.checkpoint_every=0"),
        ("a3c", "learner.log_every=0"),
        ("a3c", "learner.rl_workers=-1"),
        ("a3c", "learner.il_workers=-1"),
        ("a3c", "learner.threads=0"),
        ("a3c", "learner.rl_steps=0"),
        ("a3c", "learner.worlds.team_range=[0,8]"),
        ("a3c", "learner.worlds.max_fill=0"),
        ("bc", "learner.batch_size=0"),
        ("bc", "learner.seq_len=0"),
        ("bc", "learner.val_fraction=1.5"),
        ("bc", "learner.bc_lr=0"),
        ("dagger", "learner.dagger_workers=0"),
        ("dagger", "learner.dagger_steps=0"),
        ("dagger", "learner.episode_steps=0"),
        ("dagger", "learner.dagger_decay=0"),
        ("dagger", "learner.worlds.warehouse_fraction=2"),
    ],
)
def test_impossible_learner_values_are_config_errors_naming_the_key(learner, override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        compose_config("task=train", f"learner={learner}", override)


def test_a3c_without_any_worker_is_rejected():
    with pytest.raises(ConfigError, match="rl_workers"):
        compose_cfg("learner.rl_workers=0", "learner.il_workers=0")


def test_a_key_of_another_learner_is_rejected():
    with pytest.raises(Exception, match=r"learner\.dagger_workers"):
        compose_cfg("learner.dagger_workers=2")
    with pytest.raises(Exception, match=r"learner\.rl_steps"):
        compose_config("task=train", "learner=dagger", "learner.rl_steps=64")


def test_the_defaults_and_the_shipped_experiments_pass():
    for overrides in (
        (),
        ("learner=bc",),
        ("learner=dagger",),
        ("+experiment=primal2",),
        ("+experiment=primal2_oneshot",),
        ("learner.max_minutes=0.5", "learner.il_workers=0"),
    ):
        compose_config("task=train", *overrides)


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("learner.rl_workers=-1", "learner.rl_workers=-1"),
        ("learner.worlds.team_range=[8,4]", "learner.worlds.team_range"),
    ],
)
def test_cli_rejects_an_impossible_learner_value_before_writing(tmp_path, override, key):
    run = tmp_path / "run"
    out = primal2_cli(tmp_path, "task=train", *TINY, override, f"hydra.run.dir={run}")
    one_line_error(out, key)
    assert not run.exists()


def test_a_run_that_fails_writes_no_final_checkpoint(tmp_path, monkeypatch):
    from primal2.tasks import train

    monkeypatch.chdir(tmp_path)  # the run dir outside Hydra
    cfg = compose_config(
        "task=train",
        *TINY_TRAINING,
        "learner=bc",
        f"learner.dataset=[{tmp_path / 'no_such_dataset'}]",
        "task.progress=false",
    )
    with pytest.raises(Primal2Error, match="no_such_dataset"):
        train.run(cfg)
    assert not (tmp_path / "checkpoints").exists()


def test_the_summary_of_a_run_is_still_printed(tmp_path, monkeypatch, capsys):
    from primal2.tasks import train

    monkeypatch.chdir(tmp_path)
    summary = train.run(
        compose_cfg("learner.max_episodes=1", "task.plot=false", "task.progress=false")
    )
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == summary
    assert load_checkpoint(tmp_path / "checkpoints" / "final.pt").episode == 1
