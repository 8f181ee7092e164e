"""Experience for the learner: RL episodes cut into training segments, and imitation episodes.

RL (the paper's Sec. V-B): the team acts on its own observations with the current network; each
agent samples from the policy renormalised over its valid actions. An agent's experience is cut
into a *segment* whenever it reaches a goal (terminal: the bootstrap value is 0), when its buffer
holds ``max_segment`` steps, and at the end of the episode (both bootstrapped with the value of the
next state). Each segment remembers the LSTM state it started from, so that the gradient unrolls
the network exactly as the agent ran it.

Imitation: the expert plans the team's moves (replanned on every arrival through the lifelong
driver); the sequences of observations and expert actions of all agents train the behaviour
cloning loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from primal2.data.replay_state import EpisodeStates
from primal2.env.config import ConventionsConfig, ObservationConfig
from primal2.env.environment import Environment
from primal2.planners.base import Planner
from primal2.policy.net import Primal2Net


@dataclass
class Segment:
    """One agent's stretch of experience (``L`` steps).

    Attributes:
        maps: ``(L, C, F, F)`` float32 observations.
        goal_vector: ``(L, 3)`` float32.
        actions: ``(L,)`` int64 sampled actions.
        rewards: ``(L,)`` float32.
        values: ``(L,)`` float32 values seen while acting (for the advantages).
        valid: ``(L, 5)`` bool valid-action masks.
        bootstrap: value of the state after the segment (0 when it ends at a goal).
        state0: ``(h, c)`` LSTM state before the first step, ``(hidden,)`` each.
    """

    maps: np.ndarray
    goal_vector: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    values: np.ndarray
    valid: np.ndarray
    bootstrap: float
    state0: tuple[np.ndarray, np.ndarray]

    def __len__(self) -> int:
        return int(self.actions.shape[0])


@dataclass
class RLEpisode:
    """The segments of one RL episode and what it measured."""

    segments: list[Segment]
    stats: dict = field(default_factory=dict)


def sample_valid(probs: np.ndarray, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sample one action per row from ``probs (B, 5)`` renormalised over ``valid (B, 5)``.

    A row with no valid action (never the case with the env's masks, where staying or some move is
    always valid) falls back to the full policy.
    """
    p = probs * valid
    total = p.sum(axis=1, keepdims=True)
    p = np.where(total > 0, p / np.where(total > 0, total, 1.0), probs)
    u = rng.random((p.shape[0], 1))
    return np.minimum((np.cumsum(p, axis=1) < u).sum(axis=1), 4)


@torch.inference_mode()
def _step(net: Primal2Net, maps: np.ndarray, goal: np.ndarray, state):
    out = net(torch.from_numpy(maps), torch.from_numpy(goal), state)
    return out.policy.numpy(), out.value.numpy(), out.state


def collect_rl_episode(
    env: Environment, net: Primal2Net, rng: np.random.Generator, max_segment: int = 256
) -> RLEpisode:
    """Play one episode with the current network and cut it into segments (see module doc)."""
    n = env.num_agents
    env.reset()
    env.warm_up()
    obs = env.observe()
    valid = env.valid_actions()
    state = net.initial_state(n)
    buf: list[list[tuple]] = [[] for _ in range(n)]
    state0 = [(state[0][i].numpy().copy(), state[1][i].numpy().copy()) for i in range(n)]
    segments: list[Segment] = []
    total_reward = 0.0
    valid_hits = 0
    argmax_valid = 0
    decisions = 0
    stays = 0

    def close(i: int, bootstrap: float, new_state) -> None:
        rows = buf[i]
        if rows:
            segments.append(
                Segment(
                    maps=np.stack([r[0] for r in rows]),
                    goal_vector=np.stack([r[1] for r in rows]),
                    actions=np.array([r[2] for r in rows], dtype=np.int64),
                    rewards=np.array([r[3] for r in rows], dtype=np.float32),
                    values=np.array([r[4] for r in rows], dtype=np.float32),
                    valid=np.stack([r[5] for r in rows]),
                    bootstrap=float(bootstrap),
                    state0=state0[i],
                )
            )
        buf[i] = []
        state0[i] = (new_state[0][i].numpy().copy(), new_state[1][i].numpy().copy())

    while not env.done:
        probs, values, new_state = _step(net, obs.maps, obs.goal_vector, state)
        active = env.state.active.copy()
        actions = sample_valid(probs, valid, rng)
        actions[~active] = 0
        res = env.step(actions)
        act = np.flatnonzero(active)
        decisions += act.size
        valid_hits += int(valid[act, actions[act]].sum())
        argmax_valid += int(valid[act, probs[act].argmax(axis=1)].sum())
        stays += int((actions[act] == 0).sum())
        total_reward += float(res.rewards.sum())
        for i in act:
            buf[i].append(
                (
                    obs.maps[i],
                    obs.goal_vector[i],
                    int(actions[i]),
                    float(res.rewards[i]),
                    float(values[i]),
                    valid[i].copy(),
                )
            )
        state = new_state
        obs = env.observe()
        valid = env.valid_actions()
        full = [i for i in act if len(buf[i]) >= max_segment]
        ending = env.done
        need_value = [i for i in act if (ending or i in full) and not res.reached[i] and buf[i]]
        boot = {}
        if need_value:
            _, v_next, _ = _step(net, obs.maps, obs.goal_vector, state)
            boot = {i: float(v_next[i]) for i in need_value}
        for i in act:
            if res.reached[i]:
                close(i, 0.0, state)
            elif ending or i in full:
                close(i, boot.get(i, 0.0), state)
    m = env.metrics()
    stats = {
        "reward": total_reward / n,
        "episode_length": float(m["steps"]),
        "throughput": float(m["throughput"]),
        "goals_reached": float(m["goals_reached"]),
        "valid_rate": argmax_valid / decisions if decisions else 1.0,
        "sampled_valid_rate": valid_hits / decisions if decisions else 1.0,
        "stay_rate": stays / decisions if decisions else 0.0,
        "mean_value": float(np.mean([s.values.mean() for s in segments])) if segments else 0.0,
    }
    return RLEpisode(segments=segments, stats=stats)


@dataclass
class ImitationEpisode:
    """Team sequences of one expert episode (``T`` steps, ``N`` agents).

    Attributes:
        maps: ``(T, N, C, F, F)`` float32.
        goal_vector: ``(T, N, 3)`` float32.
        actions: ``(T, N)`` int64 expert actions.
        valid: ``(T, N, 5)`` bool valid-action masks.
        mask: ``(T, N)`` bool, steps that count (active agents).
    """

    maps: np.ndarray
    goal_vector: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    mask: np.ndarray
    stats: dict = field(default_factory=dict)


def imitation_from_states(
    states: EpisodeStates,
    observation: ObservationConfig,
    conventions: ConventionsConfig,
    agents: np.ndarray | None = None,
) -> ImitationEpisode:
    """A recorded expert episode as team sequences of ``agents (K,)`` int (default: all), its
    observations rendered for ``observation`` and masks for ``conventions``."""
    from primal2.data.reader import EpisodeRenderer

    renderer = EpisodeRenderer(states, observation, conventions)
    t_steps = states.num_steps
    keep = np.arange(states.num_agents) if agents is None else np.asarray(agents, dtype=np.int64)
    column = np.full(states.num_agents, -1, dtype=np.int64)
    column[keep] = np.arange(keep.size)
    n = keep.size
    shape = (renderer.observer.num_channels, observation.fov, observation.fov)
    maps = np.zeros((t_steps, n, *shape), dtype=np.float32)
    goal = np.zeros((t_steps, n, 3), dtype=np.float32)
    valid = np.zeros((t_steps, n, 5), dtype=bool)
    valid[..., 0] = True
    actions = np.zeros((t_steps, n), dtype=np.int64)
    mask = np.zeros((t_steps, n), dtype=bool)
    for t in range(t_steps):
        r = renderer.render(t)
        sel = column[r.agents] >= 0
        cols = column[r.agents[sel]]
        maps[t, cols] = r.maps[sel]
        goal[t, cols] = r.goal_vector[sel]
        valid[t, cols] = r.valid[sel]
        actions[t, cols] = r.action[sel]
        mask[t, cols] = True
    return ImitationEpisode(
        maps, goal, actions, valid, mask, stats={"episode_length": float(t_steps)}
    )


def collect_imitation_episode(
    env: Environment, expert: Planner, time_limit: float = 60.0
) -> ImitationEpisode | None:
    """Run the expert for one episode; None if it timed out or failed before the first step."""
    env.reset()
    env.warm_up()
    expert.reset(env)
    maps, goals, actions, valid, mask = [], [], [], [], []
    timed_out = False
    while not env.done:
        obs = env.observe()
        v = env.valid_actions()
        a = expert.act(env, time_limit)
        if expert.gave_up:
            timed_out = True
            break
        a = env.check_actions(a)
        maps.append(obs.maps)
        goals.append(obs.goal_vector)
        actions.append(a)
        valid.append(v)
        mask.append(env.state.active.copy())
        env.step(a)
    if not actions:
        return None
    a = np.stack(actions)
    vm = np.stack(valid)
    mk = np.stack(mask)
    expert_valid = vm[np.arange(a.shape[0])[:, None], np.arange(a.shape[1])[None, :], a]
    m = env.metrics()
    return ImitationEpisode(
        maps=np.stack(maps),
        goal_vector=np.stack(goals),
        actions=a,
        valid=vm,
        mask=mk,
        stats={
            "episode_length": float(len(actions)),
            "throughput": float(m["throughput"]),
            "expert_valid_rate": float(expert_valid[mk].mean()) if mk.any() else 1.0,
            "expert_timed_out": float(timed_out),
        },
    )
