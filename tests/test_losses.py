"""The training objective, the action sampler and the optimizer (primal2.policy.losses), on
hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from primal2.policy.config import LossConfig
from primal2.policy.losses import (
    a3c_loss,
    advantages,
    clip_gradients,
    discounted_returns,
    entropy,
    imitation_loss,
    learning_rate,
    make_optimizer,
    policy_loss,
    sample_actions,
    set_learning_rate,
    valid_loss,
    value_loss,
    value_mask,
)

LN2, LN5 = math.log(2.0), math.log(5.0)
ALL = torch.ones(5, dtype=torch.bool)


def close(a, b):
    torch.testing.assert_close(torch.as_tensor(a, dtype=torch.float32), torch.tensor(b))


# ------------------------------------------------------------------------------ returns


def test_discounted_returns_with_bootstrap():
    # R2 = 3 + 0.5 * 10 = 8, R1 = 2 + 0.5 * 8 = 6, R0 = 1 + 0.5 * 6 = 4
    close(discounted_returns(torch.tensor([1.0, 2.0, 3.0]), 10.0, 0.5), [4.0, 6.0, 8.0])
    # terminal: V = 0
    close(discounted_returns(torch.tensor([1.0, 2.0, 3.0]), 0.0, 0.5), [2.75, 3.5, 3.0])


def test_discounted_returns_per_agent():
    r = torch.tensor([[1.0, 0.0], [1.0, 2.0]])  # (T=2, B=2)
    close(discounted_returns(r, torch.tensor([4.0, 0.0]), 0.5), [[2.5, 1.0], [3.0, 2.0]])


def test_advantages_bootstrap_one_step():
    r, v = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 4.0], requires_grad=True)
    # A0 = 1 + .5*2 - 1, A1 = 2 + .5*4 - 2, A2 = 3 + .5*10 - 4
    a = advantages(r, v, 10.0, 0.5)
    close(a, [1.0, 2.0, 4.0])
    assert not a.requires_grad
    close(advantages(r, v, 0.0, 0.5), [1.0, 2.0, -1.0])  # terminal last step


# ------------------------------------------------------------------------------ loss terms


def test_value_mask_is_validity_of_the_argmax():
    logits = torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0, 0.0]])
    valid = torch.tensor([[True, False, True, True, True], [True, False, False, False, False]])
    close(value_mask(logits, valid), [0.0, 1.0])


def test_value_loss_masked_mean():
    v, r = torch.tensor([1.0, 2.0, 0.0]), torch.tensor([3.0, 2.0, 1.0])
    close(value_loss(v, r), (4.0 + 0.0 + 1.0) / 3)
    close(value_loss(v, r, torch.tensor([0.0, 1.0, 1.0])), 1.0 / 3)  # masked steps count as 0


def test_policy_loss():
    logits = torch.zeros(2, 5)  # uniform: log pi = -ln 5
    close(policy_loss(logits, torch.tensor([0, 1]), torch.tensor([1.0, 2.0])), 1.5 * LN5)
    logits = torch.tensor([[0.0, math.log(3.0), 0.0, 0.0, 0.0]])  # pi(1) = 3/7
    close(policy_loss(logits, torch.tensor([1]), torch.tensor([-2.0])), 2.0 * math.log(3 / 7))


def test_entropy():
    close(entropy(torch.zeros(3, 5)), LN5)
    p = torch.tensor([0.5, 0.25, 0.125, 0.0625, 0.0625])
    close(entropy(p.log().unsqueeze(0)), 1.875 * LN2)


def test_valid_loss_is_eq3():
    # sigmoid(0) = 1/2: BCE ln 2 for every action; sum over 5, mean over steps
    close(valid_loss(torch.zeros(4, 5), torch.ones(4, 5, dtype=torch.bool)), 5 * LN2)
    # sigmoid(ln 3) = 3/4: -ln(3/4) where valid, -ln(1/4) where not
    logits = torch.full((1, 5), math.log(3.0))
    valid = torch.tensor([[True, True, False, False, False]])
    close(valid_loss(logits, valid), 2 * math.log(4 / 3) + 3 * math.log(4.0))


def test_imitation_loss_is_cross_entropy():
    close(imitation_loss(torch.zeros(3, 5), torch.tensor([0, 3, 4])), LN5)
    logits = torch.tensor([[math.log(4.0), 0.0, 0.0, 0.0, 0.0]])  # pi(0) = 4/8
    close(imitation_loss(logits, torch.tensor([0])), LN2)
    close(imitation_loss(logits, torch.tensor([2])), math.log(8.0))


def test_a3c_loss_combines_the_terms_and_its_gradient():
    cfg = LossConfig(gamma=0.5)
    logits = torch.zeros(2, 5, requires_grad=True)
    values = torch.tensor([1.0, 2.0], requires_grad=True)
    terms = a3c_loss(
        logits, values, torch.tensor([0, 1]), torch.tensor([1.0, 2.0]),
        ALL.expand(2, 5), bootstrap=0.0, cfg=cfg,
    )  # fmt: skip
    # returns [2, 2]; advantages [1 + .5*2 - 1, 2 + 0 - 2] = [1, 0]
    close(terms.value, 0.5)
    close(terms.policy, 0.5 * LN5)
    close(terms.valid, 5 * LN2)
    close(terms.entropy, LN5)
    close(terms.value_mask_rate, 1.0)
    close(terms.total, 0.1 * 0.5 + 0.5 * 0.5 * LN5 + 16 * 5 * LN2 - 0.01 * LN5)
    terms.total.backward()
    # only the value term reaches the values: d/dV0 0.1 * mean((R - V)^2) = 0.1 * (V0 - R0)
    close(values.grad, [-0.1, 0.0])
    assert set(terms.as_dict()) == {
        "total", "value", "policy", "valid", "entropy", "value_mask_rate",
    }  # fmt: skip


def test_a3c_value_loss_skips_steps_with_an_invalid_argmax():
    cfg = LossConfig(gamma=0.5)
    logits = torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0]])
    valid = torch.tensor([[True, False, True, True, True], [True, True, True, True, True]])
    values = torch.tensor([1.0, 2.0], requires_grad=True)
    terms = a3c_loss(
        logits, values, torch.tensor([0, 0]), torch.tensor([1.0, 2.0]), valid, 4.0, cfg
    )
    # returns: R1 = 2 + .5*4 = 4, R0 = 1 + .5*4 = 3; step 0 masked: (0 + (4 - 2)^2) / 2
    close(terms.value, 2.0)
    close(terms.value_mask_rate, 0.5)


# ------------------------------------------------------------------------------ sampling


def test_greedy_takes_the_best_valid_action():
    logits = torch.tensor([[0.0, 5.0, 1.0, 2.0, 0.0], [3.0, 3.0, 0.0, 0.0, 0.0]])
    valid = torch.tensor([[True, False, True, True, False], [True, True, True, True, True]])
    assert sample_actions(logits, valid, greedy=True).tolist() == [3, 0]  # tie: lowest id
    assert sample_actions(logits, None, greedy=True).tolist() == [1, 0]
    # an agent with no valid action falls back to its unmasked policy
    none = torch.zeros(2, 5, dtype=torch.bool)
    assert sample_actions(logits, none, greedy=True).tolist() == [1, 0]


def test_sampling_follows_the_renormalised_policy():
    probs = torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25])
    valid = torch.tensor([True, False, True, False, True])
    n = 40_000
    g = torch.Generator().manual_seed(0)
    a = sample_actions(probs.log().expand(n, 5), valid.expand(n, 5), generator=g)
    freq = torch.bincount(a, minlength=5).float() / n
    want = torch.tensor([0.1, 0.0, 0.3, 0.0, 0.25]) / 0.65
    torch.testing.assert_close(freq, want, atol=0.01, rtol=0)
    # seeded: the same generator seed gives the same actions
    again = sample_actions(probs.log().expand(n, 5), valid.expand(n, 5), generator=g.manual_seed(0))
    assert torch.equal(a, again)


def test_temperature_sharpens_or_flattens_the_renormalised_policy():
    probs = torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25])
    valid = torch.tensor([True, False, True, False, True])
    n = 40_000
    for t in (0.5, 2.0):
        g = torch.Generator().manual_seed(1)
        a = sample_actions(probs.log().expand(n, 5), valid.expand(n, 5), generator=g, temperature=t)
        freq = torch.bincount(a, minlength=5).float() / n
        want = torch.where(valid, probs ** (1 / t), 0.0)
        torch.testing.assert_close(freq, want / want.sum(), atol=0.01, rtol=0)
    with pytest.raises(ValueError, match="temperature=0"):
        sample_actions(probs.log().expand(2, 5), temperature=0)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**31 - 1), st.booleans())
def test_masked_actions_are_always_valid(b, seed, greedy):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(b, 5, generator=g) * 5
    valid = torch.rand(b, 5, generator=g) < 0.5
    valid[:, 0] |= ~valid.any(1)
    a = sample_actions(logits, valid, greedy=greedy, generator=g)
    assert a.dtype == torch.int64 and a.shape == (b,)
    assert valid[torch.arange(b), a].all()


# ------------------------------------------------------------------------------ optimizer


def test_learning_rate_schedule():
    cfg = LossConfig()
    assert learning_rate(0, cfg) == pytest.approx(2e-5)
    assert learning_rate(20_000, cfg) == pytest.approx(2e-5 / math.sqrt(2.0))
    assert learning_rate(60_000, cfg) == pytest.approx(1e-5)


def test_make_optimizer_is_nadam_and_follows_the_schedule():
    net = nn.Linear(3, 2)
    cfg = LossConfig()
    opt = make_optimizer(net, cfg, episode=60_000)
    assert isinstance(opt, torch.optim.NAdam)
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-5)
    assert set_learning_rate(opt, 0, cfg) == pytest.approx(2e-5)
    assert opt.param_groups[0]["lr"] == pytest.approx(2e-5)


def test_gradients_are_clipped_at_10():
    net = nn.Linear(2, 1, bias=False)
    net.weight.grad = torch.tensor([[30.0, 40.0]])  # norm 50
    assert clip_gradients(net, LossConfig()) == pytest.approx(50.0)
    close(net.weight.grad, [[6.0, 8.0]])
    net.weight.grad = torch.tensor([[3.0, 4.0]])  # under the limit: untouched
    clip_gradients(net, LossConfig())
    close(net.weight.grad, [[3.0, 4.0]])


def test_the_padded_a3c_loss_is_the_length_weighted_sum_of_the_segments_losses():
    from primal2.policy.losses import a3c_loss, a3c_loss_padded, padded_returns

    g = torch.Generator().manual_seed(3)
    cfg = LossConfig()
    lengths = np.array([7, 3, 5])
    big_l, b = int(lengths.max()), lengths.size
    logits = torch.randn(big_l, b, 5, generator=g)
    values = torch.randn(big_l, b, generator=g)
    actions = torch.randint(0, 5, (big_l, b), generator=g)
    rewards = torch.randn(big_l, b, generator=g)
    valid = torch.rand(big_l, b, 5, generator=g) < 0.6
    boot = np.array([0.0, 1.5, -0.7], np.float32)
    mask = torch.from_numpy(np.arange(big_l)[:, None] < lengths[None, :])
    # Padding holds garbage: it must change nothing.
    rewards_np = np.where(mask.numpy(), rewards.numpy(), 99.0).astype(np.float32)
    returns, last = padded_returns(rewards_np, lengths, boot, cfg.gamma)
    total = int(lengths.sum())
    got = a3c_loss_padded(
        logits,
        values,
        actions,
        torch.from_numpy(rewards_np),
        torch.from_numpy(returns),
        torch.from_numpy(last),
        valid,
        mask,
        total,
        cfg,
    )
    want = {k: 0.0 for k in got.as_dict()}
    for j, n in enumerate(lengths):
        terms = a3c_loss(
            logits[:n, j],
            values[:n, j],
            actions[:n, j],
            rewards[:n, j],
            valid[:n, j],
            float(boot[j]),
            cfg,
        )
        for k, v in terms.as_dict().items():
            want[k] += n / total * v
    for k, v in got.as_dict().items():
        assert v == pytest.approx(want[k], rel=1e-5, abs=1e-6), k
