"""The learned policy as a planner (primal2.planners.learned): planner=primal2 and planner=primal,
on randomly initialised networks saved to temporary checkpoints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.config import compose_config

from primal2.env.config import Mode, ObservationConfig, PredictionAgents
from primal2.env.environment import Environment
from primal2.errors import CheckpointError, ConfigError
from primal2.planners.base import make_planner, planner_names
from primal2.planners.config import PolicyPlannerConfig
from primal2.planners.episode import run_episode
from primal2.planners.learned import LearnedPlanner, PrimalPlanner
from primal2.policy.checkpoint import save_checkpoint
from primal2.policy.config import PolicyConfig, Precision
from primal2.policy.net import InferenceNet, make_net
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

ROOT = Path(__file__).resolve().parents[1]
PRIMAL1 = ObservationConfig(channels=["agents", "own_goal", "others_goals", "obstacles"])
SMALL = PolicyConfig(name="small", conv_channels=8, hidden=32, goal_fc=4)


def checkpoint(path: Path, obs: ObservationConfig, policy: PolicyConfig = SMALL) -> Path:
    torch.manual_seed(7)
    net = make_net(policy, obs)
    return save_checkpoint(path, net, None, 0, {"observation": obs, "policy": policy})


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    return checkpoint(tmp_path_factory.mktemp("ckpt") / "primal2.pt", ObservationConfig())


@pytest.fixture(scope="module")
def maze():
    return generate_maze(20, 0.3, 5, seed=1)


def env_of(maze, n=12, mode=Mode.lifelong, obs=None, steps=24, seed=0) -> Environment:
    return Environment(maze, n, mode=mode, max_steps=steps, seed=seed, observation=obs)


def test_registered_and_a_checkpoint_is_required():
    assert {"primal2", "primal"} <= set(planner_names())
    with pytest.raises(ConfigError, match=r"planner=primal2 needs .*planner\.checkpoint"):
        make_planner(PolicyPlannerConfig())
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        make_planner(PolicyPlannerConfig(checkpoint="/nonexistent/x.pt"))


@pytest.mark.parametrize("greedy", [True, False])
@pytest.mark.parametrize("mode", [Mode.lifelong, Mode.oneshot])
def test_masked_actions_are_valid(ckpt, maze, greedy, mode):
    env = env_of(maze, mode=mode, steps=40)
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), greedy=greedy))
    checked = []

    def on_step(e, actions, reached):
        if actions is not None:
            inactive = ~before["active"]
            assert (actions[inactive] == 0).all()
            checked.append(before["mask"][before["active"], actions[before["active"]]].all())
        before["mask"], before["active"] = e.valid_actions(), e.state.active.copy()

    before: dict = {}
    result = run_episode(env, planner, on_step=on_step, track_valid=True)
    assert result.valid_rate == 1.0 and len(checked) == result.metrics["steps"] and all(checked)


def test_unmasked_random_policy_takes_invalid_actions(ckpt, maze):
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), mask_invalid=False))
    result = run_episode(env_of(maze, n=16), planner, track_valid=True)
    assert result.valid_rate < 1.0


def test_decentralized_each_agent_on_its_own_observation_and_state(ckpt, maze):
    """The batched team step equals every agent stepping its own network copy alone."""
    env = env_of(maze, n=6)
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), greedy=True))
    env.reset()
    planner.reset(env)
    alone = InferenceNet(planner.checkpoint.build_net())
    states = [alone.initial_state(1) for _ in range(6)]
    for _ in range(5):
        obs, mask = env.observe(), env.valid_actions()
        actions = planner.act(env, 60.0)
        for i in range(6):
            out = alone(
                torch.from_numpy(obs.maps[i : i + 1]),
                torch.from_numpy(obs.goal_vector[i : i + 1]),
                states[i],
            )
            states[i] = out.state
            logits = out.logits[0].masked_fill(~torch.from_numpy(mask[i]), -torch.inf)
            assert actions[i] == int(logits.argmax())
            torch.testing.assert_close(planner.state[1][i], out.state[1][0], atol=1e-5, rtol=1e-5)
        env.step(actions)


def test_bfloat16_planner_chooses_as_float32_does(maze):
    """The shipped model in bfloat16 picks float32's greedy action almost always, step after
    step on float32's trajectory (each planner carrying its own LSTM states)."""
    env = env_of(maze, n=16, steps=40)
    fp32 = make_planner(PolicyPlannerConfig(checkpoint="lifelong", greedy=True))
    bf16 = make_planner(
        PolicyPlannerConfig(checkpoint="lifelong", greedy=True, precision=Precision.bfloat16)
    )
    assert (fp32.net.precision, bf16.net.precision) == (Precision.float32, Precision.bfloat16)
    env.reset()
    fp32.reset(env)
    bf16.reset(env)
    agree = []
    for _ in range(40):
        actions = fp32.act(env, 60.0)
        agree.append(bf16.act(env, 60.0) == actions)
        env.step(actions)
    assert np.mean(agree) >= 0.97


def test_temperature_must_be_positive(ckpt):
    with pytest.raises(ConfigError, match=r"planner\.temperature=0\.0 must be > 0"):
        make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), temperature=0.0))


def test_precision_typo_is_rejected_by_the_schema():
    cfg = compose_config("planner=primal2", "planner.precision=bfloat16")
    assert cfg.planner.precision is Precision.bfloat16
    with pytest.raises(Exception, match=r"planner\.precision"):
        compose_config("planner=primal2", "planner.precision=bf16")


ROOM = ["@@@@@@@", "@.....@", "@.....@", "@.....@", "@.....@", "@.....@", "@@@@@@@"]


def test_vanished_agents_keep_their_state_and_wait(ckpt):
    starts = np.array([[1, 1], [3, 3], [5, 5], [1, 5]])
    goals = np.array([[1, 2], [3, 4], [5, 4], [2, 5]])
    env = Environment(
        Grid.from_strings(ROOM), 4, mode=Mode.oneshot, max_steps=300, starts=starts, goals=goals
    )
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), greedy=False))
    env.reset()
    planner.reset(env)
    frozen: dict[int, torch.Tensor] = {}
    after = 0  # steps checked since the first arrival
    while not env.done and after < 8:
        after += bool(frozen)
        active = env.state.active.copy()
        actions = planner.act(env, 60.0)
        assert (actions[~active] == 0).all()
        for i, h in frozen.items():
            assert torch.equal(planner.state[0][i], h)
        for i in np.flatnonzero(~active):
            frozen.setdefault(int(i), planner.state[0][i].clone())
        env.step(actions)
    assert frozen and (after == 8 or not env.state.active.any()), "no arrival in 300 steps"


def test_sampling_is_seeded(ckpt, maze):
    def run(seed: int) -> np.ndarray:
        cfg = PolicyPlannerConfig(checkpoint=str(ckpt), greedy=False, seed=seed)
        actions = []
        run_episode(env_of(maze), make_planner(cfg), on_step=lambda e, a, r: actions.append(a))
        return np.stack(actions[1:])

    a, b, c = run(0), run(0), run(1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_observation_must_match_the_checkpoint(ckpt, maze, tmp_path):
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt)))
    with pytest.raises(CheckpointError, match=r"primal2\.pt: observation\.channels"):
        planner.reset(env_of(maze, obs=PRIMAL1))
    # PRIMAL (v1): the same planner on a 4-map checkpoint
    v1 = checkpoint(tmp_path / "primal1.pt", PRIMAL1)
    planner = make_planner(PolicyPlannerConfig(name="primal", checkpoint=str(v1)))
    assert isinstance(planner, PrimalPlanner) and isinstance(planner, LearnedPlanner)
    assert planner.net.spec.in_channels == 4
    assert run_episode(env_of(maze, obs=PRIMAL1), planner, track_valid=True).valid_rate == 1.0


def test_prediction_agents_follow_the_checkpoint(ckpt, maze, tmp_path):
    visible = ObservationConfig(prediction_agents=PredictionAgents.visible)
    # A checkpoint trained on visible neighbours' predictions runs only on that observation.
    seen = checkpoint(tmp_path / "visible.pt", visible)
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(seen), threads=1))
    with pytest.raises(CheckpointError, match=r"visible\.pt: observation\.prediction_agents is "):
        planner.reset(env_of(maze))
    assert run_episode(env_of(maze, obs=visible, steps=4), planner).metrics["steps"] == 4
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), threads=1))
    with pytest.raises(CheckpointError, match=r"observation\.prediction_agents is 'all'"):
        planner.reset(env_of(maze, obs=visible))
    # A file written before the key existed: its observation section lacks it, so it was
    # trained on every agent's predictions, and loads as such.
    data = torch.load(ckpt, weights_only=True)
    del data["config"]["observation"]["prediction_agents"]
    torch.save(data, tmp_path / "old.pt")
    planner = make_planner(PolicyPlannerConfig(checkpoint=str(tmp_path / "old.pt"), threads=1))
    assert planner.checkpoint.observation["prediction_agents"] == "all"
    assert run_episode(env_of(maze, steps=4), planner).metrics["steps"] == 4
    with pytest.raises(CheckpointError, match=r"old\.pt: observation\.prediction_agents"):
        planner.reset(env_of(maze, obs=visible))


def test_threads_from_config(ckpt, maze):
    before = torch.get_num_threads()
    try:
        planner = make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), threads=1))
        planner.reset(env_of(maze))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ConfigError, match=r"planner\.threads"):
        make_planner(PolicyPlannerConfig(checkpoint=str(ckpt), threads=0))


def run_cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable, "-m", "primal2", "task=rollout", "env=maze", "env.size=20",
        "record.rerun=false", f"record.out_dir={tmp_path}", f"hydra.run.dir={tmp_path}", *args,
    ]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_cli_rollout_with_a_checkpoint(ckpt, tmp_path):
    out = run_cli(
        tmp_path, "planner=primal2", f"planner.checkpoint={ckpt}", "env.num_agents=8",
        "env.max_steps=16",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["planner"] == "primal2" and summary["steps"] == 16
    assert summary["num_agents"] == 8 and summary["valid_rate"] == 1.0
    assert (tmp_path / "episode.mcap").is_file()


@pytest.mark.slow
def test_cli_primal_v1_and_clear_errors(tmp_path):
    # Each rollout in a run dir of its own: a rollout never writes over another's episode.
    v1 = checkpoint(tmp_path / "v1.pt", PRIMAL1)
    out = run_cli(
        tmp_path / "primal", "planner=primal", f"planner.checkpoint={v1}", "env.max_steps=8"
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["planner"] == "primal"
    # a v1 checkpoint under the PRIMAL2 observation: one line naming the file and the key
    out = run_cli(
        tmp_path / "mismatch", "planner=primal2", f"planner.checkpoint={v1}", "env.max_steps=8"
    )
    assert out.returncode == 2
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and "v1.pt: observation.channels" in err[0]
    # planner=primal2 runs the shipped model by default; with no checkpoint at all it says so
    out = run_cli(
        tmp_path / "none", "planner=primal2", "planner.checkpoint=null", "env.max_steps=8"
    )
    assert out.returncode == 2 and "planner.checkpoint" in out.stderr
