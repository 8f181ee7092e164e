"""The PRIMAL2 training objective (the paper's Sec. IV-D and V-A), the action sampler and the
optimizer.

RL episodes (A3C). For one agent's ``T`` steps with rewards ``r_t``, values ``V_t = V(o_t)`` and
the value ``V_T`` of the state after the last step (0 when the last step is terminal, e.g. the
agent reached its goal):

- advantage ``A_t = r_t + gamma V_{t+1} - V_t`` (Eq. 2, one-step bootstrap), with the values
  detached;
- discounted return ``R_t = r_t + gamma R_{t+1}``, ``R_T = V_T``;
- ``L_value = mean_t m_t (R_t - V_t)^2``, where ``m_t`` is 0 when the policy's argmax action at
  ``o_t`` is invalid (the original's rule) and the mean is over all ``T`` steps;
- ``L_policy = mean_t -log pi(a_t | o_t) A_t``;
- ``H = mean_t -sum_a pi(a | o_t) log pi(a | o_t)``, the entropy bonus;
- ``L_valid = mean_t sum_a BCE(sigmoid(logit_a), v_a)`` with ``v`` the valid-action mask (Eq. 3:
  a sum over the 5 actions, a mean over the steps);
- ``L = 0.1 L_value + 0.5 L_policy + 16 L_valid - 0.01 H`` (the weights are
  :class:`primal2.config.LossConfig`).

IL episodes (behaviour cloning of the expert): ``L_imitation = mean_t -log pi(a*_t | o_t)``.

The optimizer is NAdam with learning rate ``2e-5 / sqrt(1 + 5e-5 episode)``; gradients are clipped
to a global L2 norm of 10; gamma is 0.95.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from primal2.policy.config import InvalidLabels, LossConfig


@dataclass
class LossTerms:
    """The terms of one A3C loss (scalars; ``total`` carries the gradient).

    Attributes:
        total: the weighted sum to minimise.
        value, policy, valid, entropy: the unweighted terms.
        value_mask_rate: fraction of steps whose value loss counts.
    """

    total: torch.Tensor
    value: torch.Tensor
    policy: torch.Tensor
    valid: torch.Tensor
    entropy: torch.Tensor
    value_mask_rate: torch.Tensor

    def as_dict(self) -> dict[str, float]:
        """Plain floats, for logs."""
        return {k: float(v.detach()) for k, v in self.__dict__.items()}


# ------------------------------------------------------------------------------ returns


def discounted_returns(
    rewards: torch.Tensor, bootstrap: torch.Tensor | float, gamma: float
) -> torch.Tensor:
    """``R_t = r_t + gamma R_{t+1}`` with ``R_T = bootstrap``.

    Args:
        rewards: ``(T, ...)`` rewards along dim 0.
        bootstrap: the value after the last step, ``(...)`` or a scalar (0 if terminal).
        gamma: discount factor.

    Returns:
        ``(T, ...)`` returns, same dtype as ``rewards``.
    """
    rewards = torch.as_tensor(rewards)
    out = torch.empty_like(rewards)
    running = (
        torch.as_tensor(bootstrap, dtype=rewards.dtype, device=rewards.device)
        .expand_as(rewards[0])
        .clone()
    )
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out


def advantages(
    rewards: torch.Tensor, values: torch.Tensor, bootstrap: torch.Tensor | float, gamma: float
) -> torch.Tensor:
    """The one-step bootstrapped advantage ``A_t = r_t + gamma V_{t+1} - V_t`` (Eq. 2).

    Args:
        rewards: ``(T, ...)``.
        values: ``(T, ...)`` values ``V(o_t)`` (detached here).
        bootstrap: ``V(o_T)``, ``(...)`` or a scalar; 0 when the last step is terminal.
        gamma: discount factor.

    Returns:
        ``(T, ...)`` advantages, without gradient.
    """
    v = values.detach()
    boot = torch.as_tensor(bootstrap, dtype=v.dtype, device=v.device).expand_as(v[:1])
    nxt = torch.cat([v[1:], boot], dim=0)
    return rewards + gamma * nxt - v


# ------------------------------------------------------------------------------ loss terms


def value_mask(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(...)`` float: 1 where the argmax action of ``logits (..., 5)`` is valid under
    ``valid (..., 5)`` bool, else 0 (those steps do not train the value)."""
    best = logits.detach().argmax(dim=-1, keepdim=True)
    return valid.gather(-1, best).squeeze(-1).to(logits.dtype)


def value_loss(
    values: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """``mean (mask * (returns - values)^2)`` over all elements (masked ones count as 0)."""
    sq = (returns.detach() - values) ** 2
    if mask is not None:
        sq = sq * mask
    return sq.mean()


def policy_loss(logits: torch.Tensor, actions: torch.Tensor, adv: torch.Tensor) -> torch.Tensor:
    """``mean -log pi(a | o) A`` for ``logits (..., 5)``, ``actions (...)`` int, ``adv (...)``
    (detached here)."""
    logp = F.log_softmax(logits, dim=-1).gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    return -(logp * adv.detach()).mean()


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """Mean entropy ``-sum_a pi log pi`` of the policies ``softmax(logits (..., 5))``."""
    logp = F.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(dim=-1).mean()


def valid_loss(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eq. 3: ``mean over steps of sum over actions of BCE(sigmoid(logits), valid)``.

    Args:
        logits: ``(..., 5)`` policy logits (the valid head is their sigmoid).
        valid: ``(..., 5)`` bool or {0, 1} ground-truth validity.
    """
    bce = F.binary_cross_entropy_with_logits(logits, valid.to(logits.dtype), reduction="none")
    return bce.sum(dim=-1).mean()


def imitation_targets(
    actions: torch.Tensor, valid: torch.Tensor, how: InvalidLabels = InvalidLabels.keep
) -> tuple[torch.Tensor, torch.Tensor]:
    """The expert's ``actions (N,)`` int under the rule ``how`` (``learner.invalid_labels``) for
    those the ``valid (N, 5)`` bool masks forbid: ``keep`` them, ``drop`` them or replace them by
    staying (action 0). Returns the targets ``(N,)`` and which steps imitate ``(N,)`` bool."""
    how = InvalidLabels(how)
    ok = valid.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1).bool()
    if how == InvalidLabels.keep:
        return actions, torch.ones_like(ok)
    if how == InvalidLabels.drop:
        return actions, ok
    return torch.where(ok, actions, torch.zeros_like(actions)), torch.ones_like(ok)


def convention_imitation_loss(
    logits: torch.Tensor,
    actions: torch.Tensor,
    valid: torch.Tensor,
    how: InvalidLabels = InvalidLabels.keep,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`imitation_loss` of ``logits (N, 5)`` on the targets of :func:`imitation_targets`
    (the expert's ``actions (N,)`` under the rule ``how`` for those ``valid (N, 5)`` forbids).
    Returns the loss (a zero that still back-propagates when no step imitates), the targets
    ``(N,)`` and which steps imitate ``(N,)`` bool."""
    target, imitate = imitation_targets(actions, valid, how)
    if not imitate.any():
        return logits.sum() * 0, target, imitate
    return imitation_loss(logits[imitate], target[imitate]), target, imitate


def imitation_loss(logits: torch.Tensor, expert_actions: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: mean cross-entropy ``-log pi(a* | o)`` of ``logits (..., 5)`` against
    the expert's ``expert_actions (...)`` int."""
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), expert_actions.reshape(-1).long())


def a3c_loss(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    valid: torch.Tensor,
    bootstrap: torch.Tensor | float,
    cfg: LossConfig,
) -> LossTerms:
    """The combined A3C loss of one stretch of ``T`` steps (see the module docstring).

    Args:
        logits: ``(T, ..., 5)`` policy logits.
        values: ``(T, ...)`` values.
        actions: ``(T, ...)`` int actions taken.
        rewards: ``(T, ...)`` rewards received.
        valid: ``(T, ..., 5)`` bool valid-action masks at each step.
        bootstrap: ``V(o_T)`` after the last step, ``(...)`` or a scalar; 0 if terminal.
        cfg: a :class:`primal2.config.LossConfig` node.

    Returns:
        :class:`LossTerms`.
    """
    rewards = torch.as_tensor(rewards, dtype=values.dtype)
    returns = discounted_returns(rewards, bootstrap, cfg.gamma)
    adv = advantages(rewards, values, bootstrap, cfg.gamma)
    mask = value_mask(logits, valid)
    lv = value_loss(values, returns, mask)
    lp = policy_loss(logits, actions, adv)
    lvalid = valid_loss(logits, valid)
    h = entropy(logits)
    total = (
        cfg.value_coef * lv + cfg.policy_coef * lp + cfg.valid_coef * lvalid - cfg.entropy_coef * h
    )
    return LossTerms(total, lv, lp, lvalid, h, mask.mean())


def padded_returns(
    rewards: np.ndarray, lengths: np.ndarray, bootstrap: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted returns and last-step bootstrap values of ``B`` padded segments, on the host.

    Args:
        rewards: ``(L, B)`` float32 rewards, column ``j`` real for its first ``lengths[j]`` steps.
        lengths: ``(B,)`` int steps of each segment (>= 1).
        bootstrap: ``(B,)`` the value after each segment's last step (0 if terminal).
        gamma: discount factor.

    Returns:
        ``returns (L, B)`` float32 (``R_t = r_t + gamma R_{t+1}``, ``R_n = bootstrap``; 0 in
        the padding) and ``last (L, B)`` float32: the bootstrap at each segment's last step, 0
        elsewhere (the ``V_{t+1}`` that the values of the segment itself cannot give).
    """
    big_l, b = rewards.shape
    t = np.arange(big_l)[:, None]
    inside = t < lengths[None, :]
    at_last = t == lengths[None, :] - 1
    boot = np.asarray(bootstrap, np.float32)[None, :]
    last = np.where(at_last, boot, 0.0).astype(np.float32)
    returns = np.zeros((big_l, b), np.float32)
    running = np.zeros(b, np.float32)
    # One pass backwards over time for all columns at once: a column starts at its last step
    # from its bootstrap; its padding stays 0.
    for k in range(big_l - 1, -1, -1):
        nxt = np.where(at_last[k], boot[0], running)
        running = np.where(inside[k], rewards[k] + gamma * nxt, 0.0).astype(np.float32)
        returns[k] = running
    return returns, last


def a3c_loss_padded(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    returns: torch.Tensor,
    last: torch.Tensor,
    valid: torch.Tensor,
    mask: torch.Tensor,
    total: int,
    cfg: LossConfig,
) -> LossTerms:
    """:func:`a3c_loss` of ``B`` padded segments at once: each term summed over the real steps
    (``mask``) and divided by ``total``, the agent-steps of the whole update, so that adding the
    chunks of an update gives the mean loss over its agent-steps (each segment weighted by its
    length, as :func:`a3c_loss` per segment times ``length / total``).

    Args:
        logits: ``(L, B, 5)``; values: ``(L, B)``; actions: ``(L, B)`` int;
        rewards, returns, last: ``(L, B)`` (:func:`padded_returns`);
        valid: ``(L, B, 5)`` bool; mask: ``(L, B)`` bool, the real steps;
        total: agent-steps of the update (>= the real steps here).
    """
    m = mask.to(values.dtype)
    v = values.detach()
    # V_{t+1}: the next step's value inside a segment, the bootstrap at its last step.
    nxt = torch.cat([v[1:], torch.zeros_like(v[:1])], dim=0)
    is_last = mask & ~torch.cat([mask[1:], torch.zeros_like(mask[:1])], dim=0)
    nxt = torch.where(is_last, last, nxt)
    adv = rewards + cfg.gamma * nxt - v
    vmask = value_mask(logits, valid)
    scale = 1.0 / float(total)
    lv = (((returns - values) ** 2) * vmask * m).sum() * scale
    logp_all = F.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    lp = -(logp * adv * m).sum() * scale
    bce = F.binary_cross_entropy_with_logits(logits, valid.to(logits.dtype), reduction="none")
    lvalid = (bce.sum(dim=-1) * m).sum() * scale
    h = (-(logp_all.exp() * logp_all).sum(dim=-1) * m).sum() * scale
    total_loss = (
        cfg.value_coef * lv + cfg.policy_coef * lp + cfg.valid_coef * lvalid - cfg.entropy_coef * h
    )
    return LossTerms(total_loss, lv, lp, lvalid, h, (vmask * m).sum() * scale)


# ------------------------------------------------------------------------------ acting


def sample_actions(
    logits: torch.Tensor,
    valid: torch.Tensor | None = None,
    greedy: bool = False,
    generator: torch.Generator | None = None,
    temperature: float = 1.0,
) -> torch.Tensor:
    """Actions from the policy renormalised over the valid actions.

    Args:
        logits: ``(B, 5)`` policy logits.
        valid: ``(B, 5)`` bool mask; None allows every action. A row with no valid action falls
            back to the unmasked policy.
        greedy: take the most probable allowed action (ties: lowest id) instead of sampling.
        generator: the random source of sampling.
        temperature: sample from ``softmax(logits / temperature)`` (> 0; 1 is the policy, lower
            is closer to greedy, higher closer to uniform).

    Returns:
        ``(B,)`` int64 actions.
    """
    if not temperature > 0:
        raise ValueError(f"temperature={temperature}: must be > 0")
    lg = logits.detach().float()
    if temperature != 1.0 and not greedy:
        lg = lg / temperature
    if valid is not None:
        valid = valid.to(torch.bool) | ~valid.any(dim=-1, keepdim=True)
        lg = lg.masked_fill(~valid, -math.inf)
    if greedy:
        return lg.argmax(dim=-1)
    probs = torch.softmax(lg, dim=-1)
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


# ------------------------------------------------------------------------------ optimizer


def learning_rate(episode: int, cfg: LossConfig) -> float:
    """``lr / sqrt(1 + lr_decay * episode)``."""
    return float(cfg.lr) / math.sqrt(1.0 + float(cfg.lr_decay) * float(episode))


def make_optimizer(net: nn.Module, cfg: LossConfig, episode: int = 0) -> torch.optim.NAdam:
    """NAdam over ``net``'s parameters at the learning rate of ``episode``."""
    return torch.optim.NAdam(net.parameters(), lr=learning_rate(episode, cfg))


def set_learning_rate(optimizer: torch.optim.Optimizer, episode: int, cfg: LossConfig) -> float:
    """Set every parameter group's learning rate to that of ``episode``; returns it."""
    lr = learning_rate(episode, cfg)
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr


def clip_gradients(net: nn.Module, cfg: LossConfig) -> float:
    """Clip ``net``'s gradients to the global L2 norm ``cfg.grad_clip``; returns the norm before
    clipping."""
    return float(nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip))
