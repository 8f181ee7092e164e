"""The policy layer's schemas: the network's widths (``policy``), the objective and optimizer
(``learner.loss``) and the arithmetic of the convolutions (``learner.precision``,
``planner.precision``)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

from primal2.errors import ConfigError

#: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (learner.device, planner.device).
_DEVICE = re.compile(r"auto|cpu|cuda(:[0-9]+)?")


def check_device(key: str, value: str) -> str:
    """``value`` if it is a device of the form ``auto | cpu | cuda | cuda:N``, else a
    :class:`ConfigError` naming ``key``. Whether that device exists is checked where it is used
    (:func:`primal2.policy.device.resolve_device`), so that a config loads without torch."""
    if not isinstance(value, str) or _DEVICE.fullmatch(value) is None:
        raise ConfigError(f"{key}={value!r}: expected auto, cpu, cuda or cuda:N")
    return value


class Precision(str, Enum):
    """The arithmetic of the policy network's convolutions (learner.precision and
    planner.precision; see primal2.policy.precision)."""

    float32 = "float32"
    bfloat16 = "bfloat16"


class InvalidLabels(str, Enum):
    """What imitation does with an expert action that the conventions forbid
    (learner.invalid_labels; primal2.policy.losses.imitation_targets)."""

    keep = "keep"
    drop = "drop"
    stay = "stay"


@dataclass
class PolicyConfig:
    """Widths of the PRIMAL2 actor-critic network (the paper's Sec. IV-D; primal2.policy.net)."""

    name: str = "default"
    """the option's name (policy=default|primal2_paper), kept in checkpoints"""
    conv_channels: int = 32
    """outputs of each of the six 3x3 convolutions of the two VGG blocks (paper: 128)"""
    hidden: int = 256
    """width of the concatenated features, the two FC layers and the LSTM (paper: 512)"""
    goal_fc: int = 12
    """width of the goal-vector FC layer; the last convolution gives hidden - goal_fc features"""

    def __post_init__(self) -> None:
        if self.conv_channels < 1:
            raise ConfigError(f"policy.conv_channels={self.conv_channels} must be positive")
        if not 0 < self.goal_fc < self.hidden:
            raise ConfigError(
                f"policy.goal_fc={self.goal_fc} must be in (0, policy.hidden={self.hidden})"
            )


@dataclass
class LossConfig:
    """The A3C, valid and imitation objective and its optimizer (Sec. IV-D, V-A;
    primal2.policy.losses)."""

    value_coef: float = 0.1
    """weight of the L2 value loss (masked where the argmax action is invalid)"""
    policy_coef: float = 0.5
    """weight of the policy-gradient loss -log pi(a|o) A"""
    valid_coef: float = 16.0
    """weight of the valid loss: BCE of sigmoid(logits) against the valid-action mask (Eq. 3)"""
    entropy_coef: float = 0.01
    """weight of the entropy bonus (subtracted from the loss)"""
    gamma: float = 0.95
    """discount factor of returns and advantages"""
    grad_clip: float = 10.0
    """gradients are clipped to this global L2 norm"""
    lr: float = 2e-5
    """NAdam learning rate at episode 0"""
    lr_decay: float = 5e-5
    """learning rate at episode e: lr / sqrt(1 + lr_decay * e)"""

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"learner.loss.gamma={self.gamma} must be in [0, 1]")
        if not self.lr > 0:
            raise ConfigError(f"learner.loss.lr={self.lr} must be > 0")
        if self.lr_decay < 0:
            raise ConfigError(f"learner.loss.lr_decay={self.lr_decay} must be >= 0")
        if not self.grad_clip > 0:
            raise ConfigError(f"learner.loss.grad_clip={self.grad_clip} must be > 0")
