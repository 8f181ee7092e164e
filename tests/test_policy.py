"""The PRIMAL2 network (primal2.policy.net) and its checkpoints (primal2.policy.checkpoint)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from helpers.config import compose_config
from torch import nn

from primal2.env.config import ObservationConfig
from primal2.errors import CheckpointError, ConfigError
from primal2.planners.config import PolicyPlannerConfig
from primal2.policy.checkpoint import load_checkpoint, save_checkpoint, strip_checkpoint
from primal2.policy.config import LossConfig, PolicyConfig, Precision
from primal2.policy.losses import make_optimizer, valid_loss
from primal2.policy.net import (
    InferenceNet,
    NetSpec,
    Primal2Net,
    make_net,
    make_training_net,
    num_parameters,
)

PAPER = NetSpec(in_channels=11, conv_channels=128, hidden=512, goal_fc=12)


def batch(spec: NetSpec, b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    maps = torch.rand(b, spec.in_channels, spec.fov, spec.fov, generator=g)
    goal = torch.randn(b, 3, generator=g)
    return maps, goal


# ------------------------------------------------------------------------------ shapes and sizes


def paper_parameters(c_in: int) -> int:
    """The paper-size count by hand: convolutions, goal FC, two FC, LSTM (one bias), heads."""
    c, hid = 128, 512
    conv = (c_in * 9 * c + c) + 5 * (c * 9 * c + c) + (c * 4 * (hid - 12) + (hid - 12))
    return conv + (3 * 12 + 12) + 2 * (hid * hid + hid) + (2 * hid * 4 * hid + 4 * hid) + 6 * hid


@pytest.mark.parametrize(
    ("observation", "c_in", "count"),
    [("primal2", 11, 3_634_852), ("no_corridor", 8, 3_631_396), ("primal1", 4, 3_626_788)],
)
def test_paper_size_parameter_count(observation, c_in, count):
    cfg = compose_config(f"observation={observation}", "policy=primal2_paper")
    net = make_net(cfg.policy, cfg.observation)
    assert net.spec.in_channels == c_in
    assert num_parameters(net) == count == paper_parameters(c_in)
    assert 3.62e6 < count < 3.64e6  # "3.63 M"; about 14.5 MB of float32


@pytest.mark.parametrize("observation", ["primal2", "no_corridor", "primal1"])
def test_shapes_of_the_default_net(observation):
    cfg = compose_config(f"observation={observation}")
    net = make_net(cfg.policy, cfg.observation)
    assert (net.spec.conv_channels, net.spec.hidden) == (32, 256)
    maps, goal = batch(net.spec, 7)
    out = net(maps, goal)
    assert out.logits.shape == (7, 5) and out.value.shape == (7,)
    assert out.state[0].shape == out.state[1].shape == (7, 256)
    torch.testing.assert_close(out.policy.sum(1), torch.ones(7))
    torch.testing.assert_close(out.valid, torch.sigmoid(out.logits))
    # the torso's output is hidden - goal_fc features
    assert net.torso(maps).shape == (7, 256 - 12)


def test_wrong_input_shape_names_the_expected_shape():
    net = Primal2Net(NetSpec(in_channels=4))
    with pytest.raises(ValueError, match=r"\(B, 4, 11, 11\)"):
        net(torch.zeros(2, 11, 11, 11), torch.zeros(2, 3))


def test_impossible_widths_are_config_errors():
    with pytest.raises(ConfigError, match=r"policy\.goal_fc"):
        NetSpec(in_channels=11, hidden=12, goal_fc=12)
    with pytest.raises(ConfigError, match=r"policy\.conv_channels"):
        NetSpec(in_channels=11, conv_channels=0)


def test_multiply_adds_count_every_layer():
    spec = NetSpec(in_channels=11, conv_channels=2, hidden=16, goal_fc=4)
    net = Primal2Net(spec)
    # count the multiply-adds of the actual layers with forward hooks
    total = 0

    def hook(m, inp, out):
        nonlocal total
        if isinstance(m, nn.Conv2d):
            total += out[0].numel() * m.weight[0].numel()
        elif isinstance(m, nn.Linear):
            total += m.weight.numel()

    for m in net.modules():
        if isinstance(m, nn.Conv2d | nn.Linear):
            m.register_forward_hook(hook)
    net(*batch(spec, 1))
    assert spec.multiply_adds() == total
    assert PAPER.multiply_adds() == 51_157_412


def test_lstm_equals_torch_lstm_cell():
    torch.manual_seed(0)
    net = Primal2Net(NetSpec(in_channels=4, conv_channels=4, hidden=16, goal_fc=4))
    ref = nn.LSTMCell(16, 16)
    with torch.no_grad():
        ref.weight_ih.copy_(net.lstm.weight[:, :16])
        ref.weight_hh.copy_(net.lstm.weight[:, 16:])
        ref.bias_ih.copy_(net.lstm.bias)
        ref.bias_hh.zero_()
    x, h, c = torch.randn(3, 5, 16).unbind(0)
    _, _, (h2, c2) = net.recur(x, (h, c))
    h3, c3 = ref(x, (h, c))
    torch.testing.assert_close(h2, h3)
    torch.testing.assert_close(c2, c3)


def test_agents_do_not_mix_in_a_batch():
    net = Primal2Net(NetSpec(in_channels=11))
    maps, goal = batch(net.spec, 6)
    state = (torch.randn(6, 256), torch.randn(6, 256))
    together = net(maps, goal, state)
    for i in range(6):
        alone = net(maps[i : i + 1], goal[i : i + 1], (state[0][i : i + 1], state[1][i : i + 1]))
        torch.testing.assert_close(alone.logits[0], together.logits[i], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(alone.state[1][0], together.state[1][i], atol=1e-5, rtol=1e-5)


def test_unroll_equals_stepping_and_resets_state():
    net = Primal2Net(NetSpec(in_channels=8, conv_channels=8, hidden=32, goal_fc=4))
    t, b = 4, 3
    maps, goal = batch(net.spec, t * b)
    maps, goal = maps.reshape(t, b, 8, 11, 11), goal.reshape(t, b, 3)
    reset = torch.zeros(t, b, dtype=torch.bool)
    reset[2, 1] = True
    out = net.unroll(maps, goal, reset=reset)
    assert out.logits.shape == (t, b, 5) and out.value.shape == (t, b)
    state = net.initial_state(b)
    for k in range(t):
        if k == 2:  # agent 1 starts a new episode here
            state = (state[0].clone(), state[1].clone())
            state[0][1] = 0
            state[1][1] = 0
        step = net(maps[k], goal[k], state)
        state = step.state
        torch.testing.assert_close(out.logits[k], step.logits, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.value[k], step.value, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mkldnn", [True, False])
def test_inference_net_equals_the_network(mkldnn):
    net = Primal2Net(NetSpec(in_channels=11))
    fast = InferenceNet(net, mkldnn=mkldnn)
    maps, goal = batch(net.spec, 33)
    state = (torch.randn(33, 256), torch.randn(33, 256))
    a, b = net(maps, goal, state), fast(maps, goal, state)
    torch.testing.assert_close(a.logits, b.logits, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a.value, b.value, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a.state[0], b.state[0], atol=1e-5, rtol=1e-5)
    # a snapshot: later training of the network does not reach it
    with torch.no_grad():
        net.policy_head.weight.add_(1.0)
    torch.testing.assert_close(fast(maps, goal, state).logits, b.logits)


@pytest.mark.parametrize("mkldnn", [True, False])
def test_inference_net_in_bfloat16_is_close_to_float32(mkldnn):
    net = Primal2Net(NetSpec(in_channels=11))
    fast = InferenceNet(net, mkldnn=mkldnn, precision=Precision.bfloat16)
    maps, goal = batch(net.spec, 33)
    state = (torch.randn(33, 256), torch.randn(33, 256))
    with torch.no_grad():
        a = net(maps, goal, state)
    b = fast(maps, goal, state)
    assert b.logits.dtype == b.value.dtype == b.state[0].dtype == b.state[1].dtype == torch.float32
    scale = float(a.logits.abs().max())
    torch.testing.assert_close(b.logits, a.logits, atol=0.03 * scale, rtol=0)
    torch.testing.assert_close(b.state[1], a.state[1], atol=0.03, rtol=0)
    # the torso really ran in bfloat16: not float32's result to float rounding
    assert float((b.logits - a.logits).abs().max()) > 1e-4 * scale


def test_an_unknown_precision_is_refused_by_the_schema():
    # The planner's schema checks its precision before any network is built.
    with pytest.raises(ConfigError, match=r"planner\.precision='float16'.*bfloat16"):
        PolicyPlannerConfig(precision="float16")
    assert PolicyPlannerConfig(precision="bfloat16").precision is Precision.bfloat16


def test_training_in_bfloat16_autocast_is_close_to_float32():
    cfg = compose_config("learner.precision=bfloat16", "policy.conv_channels=8", "policy.hidden=32")
    assert cfg.learner.precision is Precision.bfloat16
    half = make_training_net(cfg.policy, cfg.observation, cfg.learner.precision)
    assert half.torso_dtype == torch.bfloat16
    full = make_net(cfg.policy, cfg.observation)
    full.load_state_dict(half.state_dict())
    g = torch.Generator().manual_seed(4)
    maps = torch.rand(6, 3, half.spec.in_channels, 11, 11, generator=g)
    goal = torch.randn(6, 3, 3, generator=g)
    grads = []
    for net in (full, half):
        out = net.unroll(maps, goal)
        assert out.logits.dtype == out.state[0].dtype == torch.float32
        (out.logits.square().mean() + out.value.square().mean()).backward()
        grads.append(torch.cat([p.grad.flatten() for p in net.parameters()]))
        assert all(p.dtype == torch.float32 for p in net.parameters())
    a, b = full.unroll(maps, goal).logits, half.unroll(maps, goal).logits
    scale = float(a.detach().abs().max())
    torch.testing.assert_close(b, a, atol=0.03 * scale, rtol=0)
    assert not torch.equal(a, b)  # bfloat16 really ran
    assert float(torch.cosine_similarity(grads[0], grads[1], dim=0)) > 0.99
    with pytest.raises(Exception, match=r"learner\.precision"):
        compose_config("learner.precision=half")


def test_valid_loss_raises_the_valid_rate():
    torch.manual_seed(3)
    net = Primal2Net(NetSpec(in_channels=11, conv_channels=8, hidden=32, goal_fc=4))
    maps, goal = batch(net.spec, 64, seed=1)
    valid = torch.tensor([False, True, False, True, False]).expand(64, 5)  # fixed mask

    def valid_rate() -> float:
        with torch.no_grad():
            best = net(maps, goal).logits.argmax(1, keepdim=True)
        return valid.gather(1, best).float().mean().item()

    opt = torch.optim.NAdam(net.parameters(), lr=1e-3)
    before, losses = valid_rate(), []
    for _ in range(25):
        loss = valid_loss(net(maps, goal).logits, valid)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    after = valid_rate()
    assert losses[-1] < 0.8 * losses[0]
    assert before < 0.8 and after == 1.0, (before, after)


# ------------------------------------------------------------------------------ checkpoints


def trained(spec_policy: PolicyConfig, obs: ObservationConfig):
    """A small network and optimizer after one step, so that the optimizer has state."""
    torch.manual_seed(0)
    net = make_net(spec_policy, obs)
    opt = make_optimizer(net, LossConfig(lr=1e-3))
    maps, goal = batch(net.spec, 5)
    net(maps, goal).logits.square().mean().backward()
    opt.step()
    return net, opt, (maps, goal)


SMALL = PolicyConfig(name="small", conv_channels=4, hidden=16, goal_fc=4)


def test_checkpoint_round_trip(tmp_path):
    obs = ObservationConfig()
    net, opt, (maps, goal) = trained(SMALL, obs)
    cfg = {"observation": obs, "policy": SMALL, "env": {"num_agents": 8}}
    path = save_checkpoint(tmp_path / "run" / "ckpt.pt", net, opt, 1234, cfg, {"valid_rate": 0.5})
    assert path.is_file() and [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]
    ck = load_checkpoint(path, observation=obs, policy=SMALL)
    assert ck.episode == 1234 and ck.extra == {"valid_rate": 0.5}
    assert ck.config["env"] == {"num_agents": 8} and ck.policy["name"] == "small"
    assert ck.observation["channels"] == [c.value for c in obs.channels]
    assert ck.observation_config == obs and ck.policy_config == SMALL  # typed, as saved
    net2 = ck.build_net()
    torch.testing.assert_close(net2(maps, goal).logits, net.eval()(maps, goal).logits)
    opt2 = make_optimizer(net2, LossConfig())
    ck.restore_optimizer(opt2)
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    for k, st in s1["state"].items():
        for name, v in st.items():
            torch.testing.assert_close(s2["state"][k][name], v)
    # both take the same next step
    for o, n in ((opt, net), (opt2, net2)):
        o.zero_grad()
        n(maps, goal).value.sum().backward()
        o.step()
    for p, q in zip(net.parameters(), net2.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_strip_keeps_the_network_and_drops_the_optimizer(tmp_path):
    obs = ObservationConfig()
    net, opt, (maps, goal) = trained(SMALL, obs)
    cfg = {"observation": obs, "policy": SMALL}
    full = save_checkpoint(tmp_path / "full.pt", net, opt, 7, cfg, {"valid_rate": 0.5})
    small = strip_checkpoint(full, tmp_path / "small.pt", {"trained": "bc"})
    ck = load_checkpoint(small, observation=obs, policy=SMALL)
    assert ck.optimizer_state is None and ck.episode == 7
    assert ck.extra == {"valid_rate": 0.5, "trained": "bc"}
    assert small.stat().st_size < full.stat().st_size
    torch.testing.assert_close(ck.build_net()(maps, goal).logits, net.eval()(maps, goal).logits)


def test_checkpoint_overwrite_is_atomic_replace(tmp_path):
    obs = ObservationConfig()
    net, opt, _ = trained(SMALL, obs)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, net, None, 1, {"observation": obs, "policy": SMALL})
    save_checkpoint(path, net, opt, 2, {"observation": obs, "policy": SMALL})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]
    assert load_checkpoint(path).episode == 2


def test_save_refuses_a_config_that_does_not_describe_the_net(tmp_path):
    net, _, _ = trained(SMALL, ObservationConfig())
    with pytest.raises(ValueError, match="hidden"):
        save_checkpoint(tmp_path / "c.pt", net, None, 0, {"observation": {}, "policy": {}})


def test_mismatched_observation_names_the_file_and_key(tmp_path):
    obs = ObservationConfig()
    net, _, _ = trained(SMALL, obs)
    path = save_checkpoint(tmp_path / "c.pt", net, None, 0, {"observation": obs, "policy": SMALL})
    v1 = ObservationConfig(channels=["agents", "own_goal", "others_goals", "obstacles"])
    with pytest.raises(CheckpointError, match=r"c\.pt: observation\.channels"):
        load_checkpoint(path, observation=v1)
    with pytest.raises(CheckpointError, match=r"observation\.n_pred is 3 .* 2 was requested"):
        load_checkpoint(path, observation=ObservationConfig(n_pred=2))
    wide = PolicyConfig(conv_channels=4, hidden=32, goal_fc=4)
    with pytest.raises(CheckpointError, match=r"c\.pt: policy\.hidden is 16 .* 32"):
        load_checkpoint(path, policy=wide)
    # the name is not a width
    load_checkpoint(path, observation=obs, policy=dataclasses.replace(SMALL, name="x"))


def test_corrupt_missing_and_foreign_files(tmp_path):
    obs = ObservationConfig()
    net, opt, _ = trained(SMALL, obs)
    good = save_checkpoint(tmp_path / "good.pt", net, opt, 0, {"observation": obs, "policy": SMALL})
    data = good.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt: not a readable checkpoint"):
        load_checkpoint(cut)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match=r"junk\.pt: not a primal2 checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match=r"none\.pt: no such checkpoint file"):
        load_checkpoint(tmp_path / "none.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match=r"foreign\.pt: not a primal2 checkpoint"):
        load_checkpoint(foreign)
    # weights that do not fit the saved widths
    bad = torch.load(good, weights_only=True)
    bad["net"]["fc1.weight"] = torch.zeros(3, 3)
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"bad\.pt: the saved weights do not fit"):
        load_checkpoint(tmp_path / "bad.pt").build_net()
