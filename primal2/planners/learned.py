"""A learned policy as a planner: ``planner=primal2`` and ``planner=primal`` (PRIMAL v1).

The policy is decentralized: every agent acts on its own observation (``env.observe()``, the
paper's Sec. IV-A) and its own LSTM state, with no communication and no central search. For
speed, the whole team goes through the network in one batched forward pass per step
(:class:`primal2.policy.net.InferenceNet`); agents do not see each other's network state.

Per step, for the active agents:

1. observe: maps ``(N, C, 11, 11)`` and goal vectors ``(N, 3)``;
2. forward: logits ``(N, 5)`` and the new per-agent LSTM states ``(h, c)``, ``(N, hidden)``
   each (zero at the start of an episode; vanished one-shot agents keep theirs frozen);
3. act: with ``planner.mask_invalid`` (default), the policy renormalised over
   ``env.valid_actions()``; then a sample (default, as the original) or, with
   ``planner.greedy=true``, the argmax.

``planner.device`` (``auto``, ``cpu``, ``cuda``, ``cuda:N``) is where the forward pass runs; on
a GPU the LSTM states stay there and only the logits come back each step.
``planner.precision=bfloat16`` runs the convolutions in bfloat16, several times faster on a CPU
with bfloat16 units (AVX512-BF16, AMX) and slower, with one warning, on one without; see
:mod:`primal2.policy.precision`.

With ``planner.shield=pibt`` (beyond the paper) PIBT (:mod:`primal2.planners.pibt`) plans the
joint move, ranking each agent's candidate cells by ``distance to its goal +
planner.shield_weight * (-log pi(action))``, ties by PIBT's own rules (a pushed agent steps out
of its pusher's way, a free cell before an occupied one) and then by the policy's preference (with
``greedy=false``, ``log pi`` carries Gumbel noise, a draw of the ranking from the policy). So the
policy adds to PIBT's sense of distance instead of replacing it: at weight 0 it only takes the
place of PIBT's random tie-break; at ``inf`` its ranking comes first and the distance breaks its
ties, where every agent takes its favourite action unless that collides. Priority inheritance with backtracking then finds the
joint move that departs least from those rankings in priority order. This breaks the looping and
the deadlocks the paper names as future work, at the cost of a centralized conflict check (the
policy stays decentralized; the shield only resolves collisions).

The network and its observation config come from ``planner.checkpoint``: a path, or the name of
a model that ships with the package (:mod:`primal2.models`; ``planner=primal2`` runs the
``lifelong`` one by default, ``planner=primal2_oneshot`` the ``oneshot`` one). The env's
``observation=`` must be the checkpoint's, or the rollout stops with a
:class:`primal2.errors.CheckpointError` naming the key. ``planner=primal`` selects the 4-map
``primal1`` observation for that reason, and needs a checkpoint trained on it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from primal2.errors import ConfigError
from primal2.models import resolve_checkpoint
from primal2.planners.base import Planner, register_planner
from primal2.planners.config import PIBTConfig, PolicyPlannerConfig, Shield
from primal2.policy.checkpoint import load_checkpoint
from primal2.policy.device import resolve_device
from primal2.policy.losses import sample_actions
from primal2.policy.net import InferenceNet

if TYPE_CHECKING:
    from primal2.env.environment import Environment


@register_planner("primal2", PolicyPlannerConfig)
class LearnedPlanner(Planner):
    """A trained PRIMAL2-style policy, run decentralized (see the module docstring).

    Config keys: :class:`primal2.planners.config.PolicyPlannerConfig` (``checkpoint``,
    ``greedy``, ``mask_invalid``, ``temperature``, ``threads``, ``precision``, ``shield``,
    ``shield_weight``, ``seed``).
    """

    cfg: PolicyPlannerConfig

    def __init__(self, cfg: PolicyPlannerConfig | None = None):
        super().__init__(cfg)
        cfg = self.cfg
        if not cfg.checkpoint:
            raise ConfigError(
                f"planner={self.name} needs a trained policy: pass planner.checkpoint=PATH.pt"
            )
        self.checkpoint = load_checkpoint(resolve_checkpoint(cfg.checkpoint))
        self.device = resolve_device(cfg.device, "planner.device")
        self.net = InferenceNet(
            self.checkpoint.build_net(), precision=cfg.precision, device=self.device
        )
        self.state: tuple[torch.Tensor, torch.Tensor] | None = None
        self._pibt = None
        if cfg.shield == Shield.pibt:
            from primal2.planners.pibt import PIBTPlanner

            self._pibt = PIBTPlanner(PIBTConfig(seed=cfg.seed))

    def reset(self, env: Environment) -> None:
        super().reset(env)
        if self._pibt is not None:
            self._pibt.reset(env)
        self.checkpoint.check(observation=env.observation_cfg)
        torch.set_num_threads(self.cfg.threads)
        self.state = self.net.initial_state(env.num_agents)
        words = np.random.SeedSequence([self.cfg.seed, env.seed]).generate_state(2, dtype=np.uint32)
        self.generator = torch.Generator().manual_seed(int(words[0]) << 32 | int(words[1]))

    def act(self, env: Environment, budget: float) -> np.ndarray:
        n = env.num_agents
        if self.state is None or self.state[0].shape[0] != n:
            raise RuntimeError("LearnedPlanner.act before reset(env)")
        actions = np.zeros(n, dtype=np.int64)
        active = env.state.active
        idx = np.flatnonzero(active)
        if idx.size == 0:
            return actions
        obs = env.observe()
        with torch.inference_mode():
            if self._pibt is not None:
                logits = self._forward(env, obs, idx)
                scores = torch.log_softmax(logits / self.cfg.temperature, dim=-1)
                if not self.cfg.greedy:
                    # Gumbel-max: the candidates in the order of a draw without replacement
                    # from the policy (Plackett-Luce), so the first is a sample of it.
                    u = torch.rand(scores.shape, generator=self.generator).clamp_(1e-12, 1.0)
                    scores = scores - torch.log(-torch.log(u))
                preference = np.zeros((n, 5))
                preference[idx] = -scores.numpy()
                return self._pibt.act(
                    env, budget, preference=preference, weight=self.cfg.shield_weight
                )
            chosen = self._choose(env, obs, idx)
        actions[idx] = chosen.numpy()
        return actions

    def _forward(self, env: Environment, obs, idx: np.ndarray) -> torch.Tensor:
        """Forward the agents ``idx``, carrying their LSTM states; returns their logits."""
        everyone = idx.size == env.num_agents
        maps = torch.from_numpy(obs.maps if everyone else obs.maps[idx])
        goal = torch.from_numpy(obs.goal_vector if everyone else obs.goal_vector[idx])
        h, c = self.state
        sel = torch.from_numpy(idx).to(self.device)
        out = self.net(maps, goal, (h, c) if everyone else (h[sel], c[sel]))
        if everyone:
            self.state = out.state
        else:
            h[sel], c[sel] = out.state
        # Sampling runs on the host (its generator is seeded there): N x 5 logits come back.
        return out.logits.cpu()

    def _choose(self, env: Environment, obs, idx: np.ndarray) -> torch.Tensor:
        """Forward the agents ``idx`` and pick their actions (masked, greedy or sampled)."""
        logits = self._forward(env, obs, idx)
        everyone = idx.size == env.num_agents
        valid = None
        if self.cfg.mask_invalid:
            mask = env.valid_actions()
            valid = torch.from_numpy(mask if everyone else mask[idx])
        return sample_actions(
            logits, valid, self.cfg.greedy, self.generator, temperature=self.cfg.temperature
        )


@register_planner("primal", PolicyPlannerConfig)
class PrimalPlanner(LearnedPlanner):
    """PRIMAL (v1) as a planner: the same decentralized policy, run on a checkpoint trained on
    the 4-map ``primal1`` observation (``conf/planner/primal.yaml`` selects it)."""
