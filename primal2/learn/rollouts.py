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
from primal2.policy.net import InferenceNet, Primal2Net

#: A network that acts: the training network, or its inference-only snapshot.
Policy = Primal2Net | InferenceNet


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
def _step(net: Policy, maps: np.ndarray, goal: np.ndarray, state):
    out = net(torch.from_numpy(maps), torch.from_numpy(goal), state)
    return out.policy.numpy(), out.value.numpy(), out.state


class _World:
    """One world's part of a batched RL collection: its agents' rows, buffers and tallies."""

    def __init__(self, env: Environment, rng: np.random.Generator, offset: int, maps_dtype):
        self.env = env
        self.rng = rng
        self.n = env.num_agents
        self.rows = slice(offset, offset + self.n)
        self.maps_dtype = maps_dtype
        self.buf: list[list[tuple]] = [[] for _ in range(self.n)]
        self.state0: list[tuple[np.ndarray, np.ndarray]] = []
        self.segments: list[Segment] = []
        self.total_reward = 0.0
        self.valid_hits = self.argmax_valid = self.decisions = self.stays = 0
        self.closing: list[int] = []

    def start(self, state) -> None:
        env = self.env
        env.reset()
        env.warm_up()
        self.obs = env.observe()
        self.valid = env.valid_actions()
        h, c = state[0][self.rows], state[1][self.rows]
        self.state0 = [(h[i].numpy().copy(), c[i].numpy().copy()) for i in range(self.n)]

    def close(self, i: int, bootstrap: float, h: torch.Tensor, c: torch.Tensor) -> None:
        """End agent ``i``'s segment; ``h, c`` are this world's rows of the state after it."""
        rows = self.buf[i]
        if rows:
            self.segments.append(
                Segment(
                    maps=np.stack([r[0] for r in rows]).astype(self.maps_dtype, copy=False),
                    goal_vector=np.stack([r[1] for r in rows]),
                    actions=np.array([r[2] for r in rows], dtype=np.int64),
                    rewards=np.array([r[3] for r in rows], dtype=np.float32),
                    values=np.array([r[4] for r in rows], dtype=np.float32),
                    valid=np.stack([r[5] for r in rows]),
                    bootstrap=float(bootstrap),
                    state0=self.state0[i],
                )
            )
        self.buf[i] = []
        self.state0[i] = (h[i].numpy().copy(), c[i].numpy().copy())

    def stats(self) -> dict:
        m = self.env.metrics()
        d, segs = self.decisions, self.segments
        return {
            "reward": self.total_reward / self.n,
            "episode_length": float(m["steps"]),
            "throughput": float(m["throughput"]),
            "goals_reached": float(m["goals_reached"]),
            "valid_rate": self.argmax_valid / d if d else 1.0,
            "sampled_valid_rate": self.valid_hits / d if d else 1.0,
            "stay_rate": self.stays / d if d else 0.0,
            "mean_value": float(np.mean([s.values.mean() for s in segs])) if segs else 0.0,
            "agent_steps": float(d),
        }


def collect_rl_episode(
    env: Environment,
    net: Policy,
    rng: np.random.Generator,
    max_segment: int = 256,
    maps_dtype: type = np.float32,
) -> RLEpisode:
    """Play one episode with the current network and cut it into segments (see module doc)."""
    return collect_rl_episodes([env], net, [rng], max_segment, maps_dtype)[0]


def collect_rl_episodes(
    envs: list[Environment],
    net: Policy,
    rngs: list[np.random.Generator],
    max_segment: int = 256,
    maps_dtype: type = np.float32,
) -> list[RLEpisode]:
    """Play one episode in each of ``envs`` at once, all their agents in one batched forward
    pass per step (``learner.worlds_per_worker``), and cut each into segments (see the module
    doc). World ``k`` samples with ``rngs[k]``, so its episode is the one it would play alone
    (up to the float rounding of a larger batch). ``net`` is a :class:`Primal2Net` or an
    :class:`InferenceNet`; the segments' maps are stored as ``maps_dtype`` (float16 to travel).
    """
    worlds: list[_World] = []
    offset = 0
    for env, rng in zip(envs, rngs, strict=True):
        worlds.append(_World(env, rng, offset, maps_dtype))
        offset += env.num_agents
    state = net.initial_state(offset)
    for w in worlds:
        w.start(state)
    while True:
        live = [w for w in worlds if not w.env.done]
        if not live:
            break
        # The agents of the worlds still playing, in one batch.
        rows = np.concatenate([np.arange(w.rows.start, w.rows.stop) for w in live])
        everyone = rows.size == offset
        sel = torch.from_numpy(rows)
        maps = np.concatenate([w.obs.maps for w in live]) if len(live) > 1 else live[0].obs.maps
        goal = (
            np.concatenate([w.obs.goal_vector for w in live])
            if len(live) > 1
            else live[0].obs.goal_vector
        )
        st = state if everyone else (state[0][sel], state[1][sel])
        probs, values, new_state = _step(net, maps, goal, st)
        if everyone:
            state = new_state
        else:
            # Out of place: the states may be inference tensors, which cannot change in place.
            state = (
                state[0].index_copy(0, sel, new_state[0]),
                state[1].index_copy(0, sel, new_state[1]),
            )
        base = 0
        need: list[tuple[_World, list[int]]] = []
        for w in live:
            k = slice(base, base + w.n)
            base += w.n
            _play(w, probs[k], values[k], max_segment, need)
        boot: dict[int, dict[int, float]] = {}
        if need:
            # One forward pass for the bootstrap values of every world that needs some.
            nrows = np.concatenate([np.arange(w.rows.start, w.rows.stop) for w, _ in need])
            nsel = torch.from_numpy(nrows)
            nmaps = np.concatenate([w.obs.maps for w, _ in need])
            ngoal = np.concatenate([w.obs.goal_vector for w, _ in need])
            _, v_next, _ = _step(net, nmaps, ngoal, (state[0][nsel], state[1][nsel]))
            base = 0
            for w, ids in need:
                boot[id(w)] = {i: float(v_next[base + i]) for i in ids}
                base += w.n
        for w in live:
            h, c = state[0][w.rows], state[1][w.rows]
            b = boot.get(id(w), {})
            for i in w.closing:
                w.close(i, b.get(i, 0.0), h, c)
    return [RLEpisode(segments=w.segments, stats=w.stats()) for w in worlds]


def _play(w: _World, probs: np.ndarray, values: np.ndarray, max_segment: int, need: list) -> None:
    """Sample and take one step of world ``w`` (its agents' ``probs (n, 5)`` and ``values
    (n,)``), buffer the experience and mark the segments it closes (``w.closing``, with the
    bootstrap each needs); worlds needing bootstrap values are appended to ``need``."""
    env = w.env
    active = env.state.active.copy()
    actions = sample_valid(probs, w.valid, w.rng)
    actions[~active] = 0
    res = env.step(actions)
    act = np.flatnonzero(active)
    valid, obs = w.valid, w.obs
    w.decisions += act.size
    w.valid_hits += int(valid[act, actions[act]].sum())
    w.argmax_valid += int(valid[act, probs[act].argmax(axis=1)].sum())
    w.stays += int((actions[act] == 0).sum())
    w.total_reward += float(res.rewards.sum())
    for i in act:
        w.buf[i].append(
            (
                obs.maps[i],
                obs.goal_vector[i],
                int(actions[i]),
                float(res.rewards[i]),
                float(values[i]),
                valid[i].copy(),
            )
        )
    w.obs = env.observe()
    w.valid = env.valid_actions()
    ending = env.done
    full = {int(i) for i in act if len(w.buf[i]) >= max_segment}
    w.closing = [int(i) for i in act if res.reached[i] or ending or i in full]
    ids = [i for i in w.closing if not res.reached[i] and w.buf[i]]
    if ids:
        need.append((w, ids))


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
