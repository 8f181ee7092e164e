"""The command line's own checks of group options, before Hydra composes anything."""

from __future__ import annotations

import subprocess
import sys

from primal2.__main__ import unknown_option


def test_known_options_pass():
    assert (
        unknown_option(["planner=greedy", "env=maze", "env.size=10", "+experiment=primal2"]) is None
    )
    assert unknown_option(["-m", "planner=greedy,pibt", "hydra/launcher=basic"]) is None


def test_unknown_option_is_named_with_the_known_ones():
    msg = unknown_option(["planner=nosuchplanner"])
    assert "unknown planner 'nosuchplanner'" in msg and "greedy" in msg
    assert "experiment 'nope'" in unknown_option(["+experiment=nope"])
    assert "'foo'" in unknown_option(["planner=greedy,foo"])


def test_cli_unknown_planner_is_one_line_exit_2():
    out = subprocess.run(
        [sys.executable, "-m", "primal2", "planner=nosuchplanner"], capture_output=True, text=True
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "nosuchplanner" in lines[0]
    assert "Traceback" not in out.stderr


def test_no_overrides_is_the_main_job():
    from primal2.__main__ import MAIN_JOB, with_main_job

    assert with_main_job([]) == MAIN_JOB
    flags = ["hydra.run.dir=out", "--cfg", "job"]
    assert with_main_job(flags) == [*MAIN_JOB, *flags]
    assert with_main_job(["--cfg", "job"]) == ["--cfg", "job", *MAIN_JOB]
    late = ["--cfg", "job", "env.max_steps=8"]
    assert with_main_job(late) == ["--cfg", "job", *MAIN_JOB, "env.max_steps=8"]
    shell = ["--shell-completion", "install=bash"]
    assert with_main_job(shell) == shell
    # Keys that fit the main job adjust it.
    tweaks = ["env.max_steps=8", "env.num_agents=512", "planner.shield=pibt", "record.rerun=false"]
    assert with_main_job(tweaks) == [*MAIN_JOB, *tweaks]
    # A group option, or a key of another world, is the user's own job on the usual defaults.
    for argv in (["env.size=10"], ["planner=pibt"], ["task=evaluate"], ["+experiment=primal2"]):
        assert with_main_job(argv) == argv


def test_the_main_job_composes_the_shipped_model_on_the_warehouse():
    from helpers.config import compose_config

    from primal2.__main__ import MAIN_JOB
    from primal2.env.config import Mode, WarehouseEnvConfig
    from primal2.planners.config import PolicyPlannerConfig
    from primal2.tasks.config import RolloutTaskConfig

    cfg = compose_config(*MAIN_JOB)
    assert isinstance(cfg.task, RolloutTaskConfig) and isinstance(cfg.env, WarehouseEnvConfig)
    assert isinstance(cfg.planner, PolicyPlannerConfig)
    assert cfg.env.mode == Mode.lifelong and 100 <= cfg.env.num_agents <= 1000
    assert cfg.planner.name == "primal2" and cfg.planner.checkpoint == "lifelong"
    assert cfg.record.mcap and cfg.record.rerun
