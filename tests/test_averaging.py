"""Checkpoint weight averaging (task=average): exact means, provenance and clear errors."""

from __future__ import annotations

import json

import pytest
import torch
from helpers.config import compose_config

from primal2.env.config import ObservationConfig
from primal2.errors import CheckpointError, ConfigError
from primal2.policy.averaging import mixing_weights, write_average
from primal2.policy.checkpoint import load_checkpoint, save_checkpoint
from primal2.policy.config import PolicyConfig
from primal2.policy.net import make_net
from primal2.tasks import run_task

SMALL = PolicyConfig(conv_channels=8, hidden=32)


def _checkpoint(path, seed: int, policy: PolicyConfig = SMALL, episode: int = 0):
    torch.manual_seed(seed)
    net = make_net(policy, ObservationConfig())
    cfg = {"observation": ObservationConfig(), "policy": policy, "learner": {"mode": "lifelong"}}
    save_checkpoint(path, net, None, episode, cfg, {"note": seed})
    return net


def test_the_average_is_the_weighted_mean_of_every_tensor(tmp_path):
    a = _checkpoint(tmp_path / "a.pt", 0, episode=7)
    b = _checkpoint(tmp_path / "b.pt", 1, episode=9)
    out, sources = write_average([tmp_path / "a.pt", tmp_path / "b.pt"], tmp_path / "m.pt", [1, 3])
    ck = load_checkpoint(out, ObservationConfig(), SMALL)
    assert sources == ck.extra["averaged_from"]
    assert ck.optimizer_state is None and ck.episode == 7
    for key, pa in a.state_dict().items():
        want = 0.25 * pa.double() + 0.75 * b.state_dict()[key].double()
        torch.testing.assert_close(ck.net_state[key].double(), want, rtol=0, atol=1e-7)
    assert ck.extra["averaged_from"] == [
        {"checkpoint": str(tmp_path / "a.pt"), "weight": 0.25, "episode": 7},
        {"checkpoint": str(tmp_path / "b.pt"), "weight": 0.75, "episode": 9},
    ]
    ck.build_net()  # a working network


def test_equal_weights_by_default_and_a_checkpoint_averaged_with_itself_is_itself(tmp_path):
    assert mixing_weights([], 4).tolist() == [0.25] * 4
    a = _checkpoint(tmp_path / "a.pt", 0)
    out, _ = write_average([tmp_path / "a.pt"] * 3, tmp_path / "m.pt")
    for key, t in load_checkpoint(out).net_state.items():
        torch.testing.assert_close(t, a.state_dict()[key], rtol=0, atol=1e-7)


def test_a_checkpoint_of_another_shape_is_named(tmp_path):
    _checkpoint(tmp_path / "a.pt", 0)
    _checkpoint(tmp_path / "wide.pt", 1, PolicyConfig(conv_channels=8, hidden=64))
    with pytest.raises(CheckpointError, match=r"wide\.pt: policy\.hidden is 64"):
        write_average([tmp_path / "a.pt", tmp_path / "wide.pt"], tmp_path / "m.pt")
    assert not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("weights", [[1.0], [1.0, -1.0], [0.0, 0.0], [float("nan"), 1.0]])
def test_bad_weights_are_rejected(tmp_path, weights):
    _checkpoint(tmp_path / "a.pt", 0)
    with pytest.raises(ConfigError, match=r"task\.weights"):
        write_average([tmp_path / "a.pt"] * 2, tmp_path / "m.pt", weights)


def test_nothing_is_overwritten_and_an_empty_list_is_an_error(tmp_path):
    _checkpoint(tmp_path / "a.pt", 0)
    before = (tmp_path / "a.pt").read_bytes()
    with pytest.raises(ConfigError, match=r"a\.pt: already exists"):
        write_average([tmp_path / "a.pt"] * 2, tmp_path / "a.pt")
    assert (tmp_path / "a.pt").read_bytes() == before
    with pytest.raises(ConfigError, match=r"task\.checkpoints is empty"):
        write_average([], tmp_path / "m.pt")


def test_task_average_takes_shipped_names_and_prints_its_summary_last(tmp_path, capsys):
    out = tmp_path / "soup.pt"
    cfg = compose_config(
        "task=average",
        "task.checkpoints=[lifelong,oneshot]",
        "task.weights=[3,1]",
        f"task.out={out}",
    )
    run_task(cfg)
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["checkpoint"] == str(out)
    assert [(s["checkpoint"], s["weight"]) for s in summary["sources"]] == [
        ("lifelong", 0.75),
        ("oneshot", 0.25),
    ]
    assert load_checkpoint(out).config["learner"]["mode"] == "lifelong"


def test_task_average_rejects_a_typo():
    with pytest.raises(Exception, match="wieghts"):
        compose_config("task=average", "task.wieghts=[1]")
