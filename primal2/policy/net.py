"""The PRIMAL2 actor-critic network (the paper's Sec. IV-D, Fig. 4; the PRIMAL network).

Layers, for an observation of ``C`` maps of side ``F`` (11) and a goal vector of 3:

1. two VGG blocks, each 3 x (3x3 convolution with ``conv_channels`` outputs, ReLU) then a 2x2
   max-pool (11 -> 5 -> 2 cells);
2. a valid convolution whose kernel covers what is left (2x2 for F = 11) to
   ``hidden - goal_fc`` channels, flattened, ReLU;
3. the goal vector through an FC layer of ``goal_fc`` (12) with ReLU, concatenated: ``hidden``;
4. FC ``hidden`` (ReLU) -> FC ``hidden``, plus the concatenation (residual shortcut), ReLU;
5. an LSTM cell of ``hidden`` units; its state ``(h, c)`` is carried per agent;
6. heads from the LSTM output: the policy logits (5; a softmax gives the policy, a sigmoid on the
   same logits is the "valid" head of the valid loss) and the value (1).

As in the original, the LSTM has one bias per gate (its four gates come from one matrix on
``[x, h]``, which is also a single matmul per step) and the two heads have no bias. The paper's
widths (``policy=primal2_paper``: 128 channels, hidden 512, goal FC 12) give 3,634,852
parameters for 11 input maps (3,631,396 for 8, 3,626,788 for 4), about 14.5 MB of float32.

Every forward is batched over agents (and, in :meth:`Primal2Net.unroll`, over time for the
convolutional part); there is no loop over agents.
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from primal2.env.config import ObservationConfig
from primal2.env.observation import channel_names
from primal2.errors import ConfigError
from primal2.policy.config import PolicyConfig, Precision
from primal2.policy.precision import (
    PRECISIONS,
    Bfloat16Path,
    CpuFeatures,
    bfloat16_warning,
    cpu_features,
    torso_dtype,
)

#: The actions: 0 stay, 1 up, 2 down, 3 left, 4 right.
NUM_ACTIONS = 5
#: Length of the goal vector ``(dx/|d|, dy/|d|, min(|d|, 60))``.
GOAL_VECTOR = 3

LSTMState = tuple[torch.Tensor, torch.Tensor]


@dataclass(frozen=True)
class NetSpec:
    """Everything that fixes the network's shape (what a checkpoint must agree on).

    Attributes:
        in_channels: observation maps ``C``.
        fov: side ``F`` of the observation maps (odd, >= 4 so that two 2x2 pools leave a cell).
        conv_channels: outputs of every 3x3 convolution.
        hidden: width of the concatenated features, the FC layers and the LSTM.
        goal_fc: width of the goal-vector FC layer (< hidden).
    """

    in_channels: int
    fov: int = ObservationConfig.fov
    conv_channels: int = PolicyConfig.conv_channels
    hidden: int = PolicyConfig.hidden
    goal_fc: int = PolicyConfig.goal_fc

    def __post_init__(self):
        if self.fov // 4 < 1:
            raise ConfigError(f"observation.fov={self.fov} is too small for two 2x2 max-pools")
        if not 0 < self.goal_fc < self.hidden:
            raise ConfigError(
                f"policy.goal_fc={self.goal_fc} must be in (0, policy.hidden={self.hidden})"
            )
        if self.conv_channels < 1:
            raise ConfigError(f"policy.conv_channels={self.conv_channels} must be positive")
        if self.in_channels < 1:
            raise ConfigError("observation.channels: the network needs at least one map")

    @classmethod
    def from_config(cls, policy: PolicyConfig, observation: ObservationConfig) -> NetSpec:
        """The spec of a network of ``policy``'s widths on ``observation``'s channels."""
        return cls(
            in_channels=len(channel_names(observation)),
            fov=observation.fov,
            conv_channels=policy.conv_channels,
            hidden=policy.hidden,
            goal_fc=policy.goal_fc,
        )

    @property
    def last_kernel(self) -> int:
        """Side of the maps after the two pools, covered by the last (valid) convolution."""
        return self.fov // 2 // 2

    def multiply_adds(self) -> int:
        """Multiply-adds of one agent's forward step (convolutions, FC layers, LSTM, heads)."""
        c, k, f = self.conv_channels, self.last_kernel, self.fov
        s1, s2 = f * f, (f // 2) ** 2
        conv = s1 * 9 * (self.in_channels * c + 2 * c * c) + s2 * 9 * 3 * c * c
        conv += k * k * c * (self.hidden - self.goal_fc)
        fc = GOAL_VECTOR * self.goal_fc + 2 * self.hidden * self.hidden
        lstm = 2 * self.hidden * 4 * self.hidden
        heads = self.hidden * (NUM_ACTIONS + 1)
        return conv + fc + lstm + heads


@dataclass
class NetOutput:
    """One forward step for ``B`` agents.

    Attributes:
        logits: ``(B, 5)`` policy logits; ``softmax`` is the policy, ``sigmoid`` the valid head.
        value: ``(B,)`` state value.
        state: the LSTM state ``(h, c)`` after this step, ``(B, hidden)`` each.
    """

    logits: torch.Tensor
    value: torch.Tensor
    state: LSTMState

    @property
    def policy(self) -> torch.Tensor:
        """``(B, 5)`` action probabilities."""
        return torch.softmax(self.logits, dim=-1)

    @property
    def valid(self) -> torch.Tensor:
        """``(B, 5)`` predicted validity of each action (sigmoid of the logits; Eq. 3)."""
        return torch.sigmoid(self.logits)


def _normalized_columns_(weight: torch.Tensor, std: float) -> None:
    """The original's head initialiser: Gaussian rows scaled to norm ``std`` per output."""
    with torch.no_grad():
        weight.normal_()
        weight.mul_(std / weight.norm(dim=1, keepdim=True))


class Primal2Net(nn.Module):
    """The PRIMAL2 actor-critic network (see the module docstring for the layers).

    Args:
        spec: the widths and input shape.
    """

    def __init__(self, spec: NetSpec):
        super().__init__()
        self.spec = spec
        c, hid = spec.conv_channels, spec.hidden
        layers: list[nn.Module] = []
        cin = spec.in_channels
        for _block in range(2):
            for _ in range(3):
                layers += [nn.Conv2d(cin, c, 3, padding=1), nn.ReLU(inplace=True)]
                cin = c
            layers.append(nn.MaxPool2d(2))
        layers += [nn.Conv2d(c, hid - spec.goal_fc, spec.last_kernel), nn.Flatten(), nn.ReLU()]
        self.torso = nn.Sequential(*layers)
        self.goal_fc = nn.Linear(GOAL_VECTOR, spec.goal_fc)
        self.fc1 = nn.Linear(hid, hid)
        self.fc2 = nn.Linear(hid, hid)
        # LSTM gates (input, forget, cell, output) from one matrix on [x, h].
        self.lstm = nn.Linear(2 * hid, 4 * hid)
        self.policy_head = nn.Linear(hid, NUM_ACTIONS, bias=False)
        self.value_head = nn.Linear(hid, 1, bias=False)
        #: The convolutions' arithmetic: float32, or bfloat16 under autocast (weights, gradients
        #: and everything after the torso stay float32); see :func:`make_training_net`.
        self.torso_dtype = torch.float32
        #: Run the convolutions in channels_last layout (training nets: faster backward passes
        #: on oneDNN and cuDNN); the weights keep their shapes, only their strides change.
        self.channels_last = False
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The original's initialisation: variance scaling (fan-in) for convolutions and FC
        layers, Glorot input and orthogonal recurrent LSTM weights with forget bias 1, and
        normalised columns for the heads (std 1/5 policy, 1 value)."""
        for m in [*self.torso, self.goal_fc, self.fc1, self.fc2]:
            if isinstance(m, nn.Conv2d | nn.Linear):
                # std 1/sqrt(fan_in) after truncation at 2 std (0.8796 = that truncation's
                # std ratio), as Keras' VarianceScaling.
                std = 1.0 / math.sqrt(m.weight[0].numel()) / 0.87962566
                nn.init.trunc_normal_(m.weight, std=std, a=-2 * std, b=2 * std)
                nn.init.zeros_(m.bias)
        hid = self.spec.hidden
        w = self.lstm.weight
        with torch.no_grad():
            nn.init.xavier_uniform_(w[:, :hid])
            for g in range(4):
                nn.init.orthogonal_(w[g * hid : (g + 1) * hid, hid:])
            self.lstm.bias.zero_()
            self.lstm.bias[hid : 2 * hid] = 1.0
        _normalized_columns_(self.policy_head.weight, 1.0 / NUM_ACTIONS)
        _normalized_columns_(self.value_head.weight, 1.0)

    # ------------------------------------------------------------------------------------------
    def initial_state(self, batch: int) -> LSTMState:
        """Zero LSTM state ``(h, c)``, ``(batch, hidden)`` each, on the network's device."""
        p = self.lstm.weight
        z = torch.zeros(batch, self.spec.hidden, dtype=p.dtype, device=p.device)
        return z, z.clone()

    def features(self, maps: torch.Tensor, goal_vector: torch.Tensor) -> torch.Tensor:
        """The LSTM input ``(B, hidden)`` of ``maps (B, C, F, F)`` and ``goal_vector (B, 3)``."""
        s = self.spec
        if maps.shape[1:] != (s.in_channels, s.fov, s.fov):
            raise ValueError(
                f"maps of shape {tuple(maps.shape)}: the network takes (B, {s.in_channels}, "
                f"{s.fov}, {s.fov})"
            )
        if self.channels_last:
            maps = maps.contiguous(memory_format=torch.channels_last)
        if self.torso_dtype == torch.float32:
            return self.combine(self.torso(maps), goal_vector)
        with torch.autocast(maps.device.type, dtype=self.torso_dtype):
            z = self.torso(maps)
        return self.combine(z.float(), goal_vector)

    def combine(self, map_features: torch.Tensor, goal_vector: torch.Tensor) -> torch.Tensor:
        """The LSTM input ``(B, hidden)`` from the torso's ``(B, hidden - goal_fc)`` features and
        the goal vectors ``(B, 3)``: concatenation, two FC layers and the residual shortcut."""
        x = torch.cat([map_features, F.relu(self.goal_fc(goal_vector))], dim=1)
        return F.relu(self.fc2(F.relu(self.fc1(x))) + x)

    def recur(
        self, x: torch.Tensor, state: LSTMState
    ) -> tuple[torch.Tensor, torch.Tensor, LSTMState]:
        """One LSTM step and the heads: ``x (B, hidden)`` -> logits ``(B, 5)``, value ``(B,)``,
        new state."""
        h, c = state
        gates = self.lstm(torch.cat([x, h], dim=1))
        i, f, g, o = gates.chunk(4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return self.policy_head(h), self.value_head(h).squeeze(1), (h, c)

    def forward(
        self, maps: torch.Tensor, goal_vector: torch.Tensor, state: LSTMState | None = None
    ) -> NetOutput:
        """One step for ``B`` agents.

        Args:
            maps: ``(B, C, F, F)`` float32 observation maps.
            goal_vector: ``(B, 3)`` float32 goal vectors.
            state: ``(h, c)``, ``(B, hidden)`` each; zeros if None.

        Returns:
            :class:`NetOutput` (logits ``(B, 5)``, value ``(B,)``, the new state).
        """
        if state is None:
            state = self.initial_state(maps.shape[0])
        logits, value, state = self.recur(self.features(maps, goal_vector), state)
        return NetOutput(logits, value, state)

    def unroll(
        self,
        maps: torch.Tensor,
        goal_vector: torch.Tensor,
        state: LSTMState | None = None,
        reset: torch.Tensor | None = None,
    ) -> NetOutput:
        """``T`` steps of ``B`` agents (training on episodes): the convolutions run once on all
        ``T * B`` observations, the LSTM steps through time.

        Args:
            maps: ``(T, B, C, F, F)``.
            goal_vector: ``(T, B, 3)``.
            state: ``(h, c)`` before step 0, ``(B, hidden)`` each; zeros if None.
            reset: ``(T, B)`` bool, zero the state before this step (a new episode starts).

        Returns:
            :class:`NetOutput` with logits ``(T, B, 5)``, value ``(T, B)`` and the final state.
        """
        t, b = maps.shape[:2]
        x = self.features(maps.reshape(t * b, *maps.shape[2:]), goal_vector.reshape(t * b, -1))
        x = x.reshape(t, b, -1)
        if state is None:
            state = self.initial_state(b)
        logits, values = [], []
        for k in range(t):
            if reset is not None:
                keep = (~reset[k]).to(x.dtype).unsqueeze(1)
                state = (state[0] * keep, state[1] * keep)
            lg, v, state = self.recur(x[k], state)
            logits.append(lg)
            values.append(v)
        return NetOutput(torch.stack(logits), torch.stack(values), state)


class InferenceNet:
    """A frozen snapshot of a :class:`Primal2Net` for fast batched inference (no gradients).

    The convolutional torso runs on oneDNN (MKL-DNN) tensors with its weights packed once, here,
    instead of at every call: on a 2-core CPU this is 1.3-1.7x faster than the eager NCHW network
    (``benchmarks/bench_inference.py``). Where oneDNN is not available the torso runs in
    ``channels_last`` layout. Outputs equal the network's up to float rounding. Build a new
    snapshot after the network's weights change.

    With bfloat16 ``precision`` the torso (about 95 % of the multiply-adds) runs in bfloat16
    with float32 accumulation. On a CPU with bfloat16 units (AVX512-BF16, AMX) oneDNN runs it
    2.5-4.5x faster than float32; on other CPUs it runs the way
    :mod:`primal2.policy.precision` describes (emulated by oneDNN, or as plain PyTorch bfloat16
    convolutions where oneDNN has no bfloat16 kernels), slower than float32 and with one
    warning, never an error. The FC layers, the LSTM (and its state) and the heads stay
    float32. The logits then differ from the float32 network's by about 1 % of their scale.

    On a CUDA ``device`` the whole snapshot lives on the GPU (the torso in channels_last layout,
    in bfloat16 where asked, which CUDA GPUs since Ampere run natively): inputs may come from the
    host, outputs and the LSTM state stay on the device.

    Args:
        net: the network (copied; later changes to it do not reach the snapshot).
        mkldnn: use oneDNN where available (CPU only).
        precision: the torso's arithmetic (``planner.precision``).
        features: the CPU's bfloat16 features; this machine's if None.
        device: where the snapshot runs (``planner.device``, resolved).

    Attributes:
        precision: the torso's arithmetic.
        mkldnn: whether the torso runs on oneDNN tensors.
        device: where it runs.
    """

    def __init__(
        self,
        net: Primal2Net,
        mkldnn: bool = True,
        precision: Precision = Precision.float32,
        features: CpuFeatures | None = None,
        device: torch.device | str = "cpu",
    ):
        self.device = torch.device(device)
        on_cpu = self.device.type == "cpu"
        self.net = copy.deepcopy(net).eval().requires_grad_(False).to(self.device)
        self.net.to(memory_format=torch.contiguous_format)
        self.spec = net.spec
        self.precision = precision
        self.dtype = PRECISIONS[precision]
        path = (features or cpu_features()).bfloat16_path if on_cpu else Bfloat16Path.native
        self.mkldnn = bool(mkldnn) and on_cpu and torch.backends.mkldnn.is_available()
        if precision == Precision.bfloat16 and path is Bfloat16Path.eager:
            self.mkldnn = False
        # The torso without its Flatten and ReLU, which run on dense tensors.
        torso = copy.deepcopy(self.net.torso[:-2])
        self._torso = None
        if self.mkldnn:
            try:
                self._torso = onednn_torso(torso, self.dtype)
            except RuntimeError:
                # oneDNN refused the weights (a CPU feature the detection missed): the eager
                # path computes the same.
                self.mkldnn = False
                path = Bfloat16Path.eager
        if self._torso is None:
            self._torso = torso.to(dtype=self.dtype, memory_format=torch.channels_last)
        if precision == Precision.bfloat16:
            message = bfloat16_warning("planner.precision", path)
            if message is not None:
                warnings.warn(message, RuntimeWarning, stacklevel=2)

    def initial_state(self, batch: int) -> LSTMState:
        """Zero LSTM state ``(h, c)``, ``(batch, hidden)`` each."""
        return self.net.initial_state(batch)

    @torch.inference_mode()
    def __call__(
        self, maps: torch.Tensor, goal_vector: torch.Tensor, state: LSTMState | None = None
    ) -> NetOutput:
        """As :meth:`Primal2Net.forward`: ``maps (B, C, F, F)``, ``goal_vector (B, 3)``."""
        s = self.spec
        if maps.shape[1:] != (s.in_channels, s.fov, s.fov):
            raise ValueError(
                f"maps of shape {tuple(maps.shape)}: the network takes (B, {s.in_channels}, "
                f"{s.fov}, {s.fov})"
            )
        if state is None:
            state = self.initial_state(maps.shape[0])
        maps = maps.to(self.device, non_blocking=True).float()
        goal_vector = goal_vector.to(self.device, non_blocking=True)
        if self.mkldnn:
            z = self._torso(maps.to_mkldnn(self.dtype)).to_dense(torch.float32)
        else:
            x = maps.to(self.dtype).contiguous(memory_format=torch.channels_last)
            z = self._torso(x).float()
        x = self.net.combine(F.relu(z.flatten(1)), goal_vector.float())
        logits, value, state = self.net.recur(x, state)
        return NetOutput(logits, value, state)


def onednn_torso(torso: nn.Sequential, dtype: torch.dtype) -> nn.Module:
    """A copy of ``torso`` on oneDNN tensors, its weights packed once in ``dtype``.

    Raises:
        RuntimeError: oneDNN cannot pack weights of ``dtype`` on this CPU.
    """
    with warnings.catch_warnings():
        # torch.utils.mkldnn's modules are built on the deprecated torch.jit.script_method
        warnings.simplefilter("ignore", DeprecationWarning)
        from torch.utils import mkldnn as mkldnn_utils

        return mkldnn_utils.to_mkldnn(copy.deepcopy(torso), dtype=dtype)


def num_parameters(net: nn.Module) -> int:
    """The number of trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def make_net(policy: PolicyConfig, observation: ObservationConfig) -> Primal2Net:
    """A freshly initialised network of ``policy``'s widths on ``observation``'s channels."""
    return Primal2Net(NetSpec.from_config(policy, observation))


def make_training_net(
    policy: PolicyConfig, observation: ObservationConfig, precision: Precision
) -> Primal2Net:
    """:func:`make_net`, its convolutions in ``precision`` (``learner.precision``: float32, or
    bfloat16 under autocast: 1.5x faster for the default net and 2.2x for the paper's on a CPU
    with AMX, slower on one without bfloat16 units) and in channels_last layout (a forward and
    backward pass about 1.3x faster than NCHW on a 2-core AVX2 CPU,
    ``benchmarks/bench_training.py --what step``)."""
    net = make_net(policy, observation)
    net.torso_dtype = torso_dtype(precision, "learner.precision")
    net.to(memory_format=torch.channels_last)
    net.channels_last = True
    return net
