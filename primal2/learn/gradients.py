"""Gradients of the training objective on collected experience.

With ``learner.update=gradients`` the workers compute them and a gradient travels as a list of
float32 arrays, one per parameter of ``net.parameters()`` in order, so that the learner can apply
it to its own copy of the network. With ``learner.update=experience`` the learner computes the
same losses itself, on its device (:func:`episode_backward`, :func:`imitation_backward`, then
:func:`optimizer_step`); observations may arrive as float16 and are widened on the device.
"""

from __future__ import annotations

import numpy as np
import torch

from primal2.learn.rollouts import ImitationEpisode, Segment
from primal2.policy.config import InvalidLabels, LossConfig
from primal2.policy.losses import (
    a3c_loss_padded,
    clip_gradients,
    convention_imitation_loss,
    padded_returns,
    valid_loss,
)
from primal2.policy.net import Primal2Net

Gradient = list[np.ndarray]


def _collect(net: Primal2Net) -> Gradient:
    """The parameters' gradients in ``net.parameters()`` order (zeros where there is none)."""
    return [
        p.grad.detach().cpu().numpy().copy()
        if p.grad is not None
        else np.zeros(p.shape, np.float32)
        for p in net.parameters()
    ]


def _device(net: Primal2Net) -> torch.device:
    return net.lstm.weight.device


def _tensor(a: np.ndarray, device: torch.device, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``a`` on ``device`` (float16 observations travel narrow and are widened there)."""
    a = np.ascontiguousarray(a)
    if not a.flags.writeable:  # read-only from Ray's object store; torch wants to own it
        a = a.copy()
    t = torch.from_numpy(a).to(device, non_blocking=True)
    return t if dtype is None else t.to(dtype)


def _unroll(
    net: Primal2Net,
    maps: torch.Tensor,
    goal_vector: torch.Tensor,
    state0: tuple[torch.Tensor, torch.Tensor],
    value_head_only: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits ``(L, B, 5)`` and values ``(L, B)`` of :meth:`Primal2Net.unroll`. With
    ``value_head_only`` everything below the value head runs without autograd (its gradient would
    be thrown away) and only the values carry a gradient, to the value head's weight."""
    if not value_head_only:
        out = net.unroll(maps, goal_vector, state0)
        return out.logits, out.value
    hidden: list[torch.Tensor] = []
    hook = net.value_head.register_forward_hook(lambda _m, inp, _out: hidden.append(inp[0]))
    try:
        with torch.no_grad():
            out = net.unroll(maps, goal_vector, state0)
    finally:
        hook.remove()
    return out.logits, net.value_head(torch.stack(hidden)).squeeze(-1)


def segment_gradient(
    net: Primal2Net, seg: Segment, loss_cfg: LossConfig, value_head_only: bool = False
) -> tuple[Gradient, dict]:
    """The A3C gradient of one agent's segment (``learner.rl_update=segment``): unroll the
    network from the segment's starting LSTM state, then back-propagate the combined loss (value,
    policy, valid, entropy); :func:`episode_gradient` of that one segment. With
    ``value_head_only`` (a critic warm-up) only the value head's gradient is computed: the value
    loss's, since no other term reaches that layer."""
    return episode_gradient(net, [seg], loss_cfg, value_head_only)


def episode_gradient(
    net: Primal2Net,
    segments: list[Segment],
    loss_cfg: LossConfig,
    value_head_only: bool = False,
    chunk_steps: int = 1024,
) -> tuple[Gradient, dict]:
    """The A3C gradient of a whole RL episode (``learner.rl_update=episode``): the mean of its
    segments' gradients (:func:`segment_gradient`) weighted by their lengths, which is the
    gradient of the mean loss over the episode's agent-steps. See :func:`episode_backward`;
    returns the gradient and the length-weighted means of the loss terms."""
    net.zero_grad(set_to_none=True)
    means = episode_backward(net, segments, loss_cfg, value_head_only, chunk_steps)
    return _collect(net), means


def episode_backward(
    net: Primal2Net,
    segments: list[Segment],
    loss_cfg: LossConfig,
    value_head_only: bool = False,
    chunk_steps: int = 1024,
) -> dict:
    """Add the gradient of the mean A3C loss over ``segments``' agent-steps to ``net``'s
    ``.grad`` (on the network's device), and return the length-weighted means of the loss terms.

    The segments are unrolled together, longest first, in chunks of at most ``chunk_steps``
    padded agent-steps (``(L, B, C, F, F)`` per chunk, ``B = chunk_steps // L``): each segment
    starts from its own LSTM state and its padding comes after its last step, so the padding
    changes nothing. Each chunk is back-propagated on its own and the gradients add up, which
    bounds the memory whatever the team size.
    """
    device = _device(net)
    total = sum(len(s) for s in segments)
    means: dict[str, float] = {}
    order = sorted(segments, key=len, reverse=True)
    start = 0
    while start < len(order):
        length = len(order[start])
        chunk = order[start : start + max(1, chunk_steps // length)]
        start += len(chunk)
        # Padded (L, B, ...) arrays in the segments' own dtype (float16 maps stay narrow until
        # they reach the device).
        maps = np.zeros((length, len(chunk), *chunk[0].maps.shape[1:]), chunk[0].maps.dtype)
        goal = np.zeros((length, len(chunk), chunk[0].goal_vector.shape[1]), np.float32)
        actions = np.zeros((length, len(chunk)), np.int64)
        rewards = np.zeros((length, len(chunk)), np.float32)
        valid = np.zeros((length, len(chunk), 5), bool)
        for j, seg in enumerate(chunk):
            maps[: len(seg), j] = seg.maps
            goal[: len(seg), j] = seg.goal_vector
            actions[: len(seg), j] = seg.actions
            rewards[: len(seg), j] = seg.rewards
            valid[: len(seg), j] = seg.valid
        state0 = tuple(_tensor(np.stack([seg.state0[k] for seg in chunk]), device) for k in (0, 1))
        logits, values = _unroll(
            net,
            _tensor(maps, device, torch.float32),
            _tensor(goal, device),
            state0,
            value_head_only,
        )
        lengths = np.array([len(seg) for seg in chunk], np.int64)
        boot = np.array([seg.bootstrap for seg in chunk], np.float32)
        returns, last = padded_returns(rewards, lengths, boot, loss_cfg.gamma)
        mask = np.arange(length)[:, None] < lengths[None, :]
        terms = a3c_loss_padded(
            logits,
            values,
            _tensor(actions, device),
            _tensor(rewards, device),
            _tensor(returns, device),
            _tensor(last, device),
            _tensor(valid, device),
            _tensor(mask, device),
            total,
            loss_cfg,
        )
        terms.total.backward()
        # The chunk's share of the means: one transfer to the host per chunk.
        for key, value in terms.as_dict().items():
            means[key] = means.get(key, 0.0) + value
    return means


def imitation_gradient(
    net: Primal2Net,
    ep: ImitationEpisode,
    loss_cfg: LossConfig,
    with_valid: bool = True,
    invalid_labels: InvalidLabels = InvalidLabels.keep,
) -> tuple[Gradient, dict]:
    """The behaviour-cloning gradient of a team's expert episode (all agents unrolled together,
    inactive steps left out), with the valid loss when ``with_valid`` (``learner.il_valid``);
    expert actions the conventions forbid are treated by ``invalid_labels``
    (:func:`primal2.policy.losses.imitation_targets`). Its stats: the imitation loss, the
    argmax's accuracy and valid rate, and the valid loss when it is trained."""
    net.zero_grad(set_to_none=True)
    stats = imitation_backward(net, ep, loss_cfg, with_valid, invalid_labels)
    return _collect(net), stats


def imitation_backward(
    net: Primal2Net,
    ep: ImitationEpisode,
    loss_cfg: LossConfig,
    with_valid: bool = True,
    invalid_labels: InvalidLabels = InvalidLabels.keep,
) -> dict:
    """Add the gradient of :func:`imitation_gradient`'s loss to ``net``'s ``.grad`` (on the
    network's device); returns its stats."""
    device = _device(net)
    out = net.unroll(_tensor(ep.maps, device, torch.float32), _tensor(ep.goal_vector, device))
    mask = _tensor(ep.mask, device)
    logits = out.logits[mask]
    valid = _tensor(ep.valid, device)[mask]
    actions = _tensor(ep.actions, device)[mask]
    bc, target, imitate = convention_imitation_loss(logits, actions, valid, invalid_labels)
    logits_i, actions = logits[imitate], target[imitate]
    total = bc
    stats = {"imitation_loss": float(bc.detach())}
    if with_valid:
        lv = valid_loss(logits, valid)
        total = total + loss_cfg.valid_coef * lv
        stats["valid_loss"] = float(lv.detach())
    total.backward()
    with torch.no_grad():
        hits = (logits_i.argmax(dim=-1) == actions).float()
        stats["imitation_accuracy"] = float(hits.mean()) if hits.numel() else 0.0
        # The argmax's validity on the expert's states, with or without the valid loss.
        best_valid = valid.gather(-1, logits.argmax(dim=-1, keepdim=True)).float()
        stats["valid_rate"] = float(best_valid.mean()) if best_valid.numel() else 1.0
    return stats


def apply_gradient(
    net: Primal2Net, optimizer: torch.optim.Optimizer, grad: Gradient, loss_cfg: LossConfig
) -> float:
    """Load ``grad`` into ``net``'s parameters, clip its global norm to ``loss_cfg.grad_clip``
    and take one optimizer step; returns the norm before clipping."""
    params = list(net.parameters())
    if len(grad) != len(params):
        raise ValueError(f"gradient has {len(grad)} tensors, the network {len(params)} parameters")
    for p, g in zip(params, grad, strict=True):
        # A copy: gradients from Ray's object store are read-only, and clipping scales in place.
        p.grad = torch.from_numpy(np.array(g, dtype=np.float32)).reshape(p.shape).to(p.device)
    return optimizer_step(net, optimizer, loss_cfg)


def optimizer_step(
    net: Primal2Net, optimizer: torch.optim.Optimizer, loss_cfg: LossConfig
) -> float:
    """Clip ``net``'s gradients to the global norm ``loss_cfg.grad_clip``, take one optimizer
    step and clear them; returns the norm before clipping."""
    norm = clip_gradients(net, loss_cfg)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return norm
