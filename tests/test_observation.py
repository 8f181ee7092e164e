"""The observation channels value by value (env/observation.py), and the goal vector.

Hand-derived values on small scenes, plus a plain-Python reference of every channel compared on
random scenes.
"""

from __future__ import annotations

from collections import deque

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env import observation
from primal2.env.config import Mode, ObservationConfig, PredictionAgents
from primal2.env.conventions import blocking_map
from primal2.env.environment import Environment
from primal2.env.observation import channel_names
from primal2.errors import ConfigError
from primal2.world.corridors import corridors
from primal2.world.grid import Grid
from primal2.world.maze import generate_maze

# Corridors: L (3,1) (4,1) (5,1) (5,2) (5,3), endpoints (3,1), (5,3), deltas -2,-2 / 2,2;
#            R (3,7) (4,7) (5,7) (5,6) (5,5), endpoints (3,7), (5,5), deltas 2,-2 / -2,2;
#            D (6,4) tip (7,4), a dead end. (5,4) is the decision point of all three.
SCENE = Grid.from_strings(
    [
        "@@@@@@@@@",
        "@.......@",
        "@.......@",
        "@.@@@@@.@",
        "@.@@@@@.@",
        "@.......@",
        "@@@@.@@@@",
        "@@@@.@@@@",
        "@@@@@@@@@",
    ]
)
ROOM = Grid.from_strings(["@@@@@@@", *["@.....@"] * 5, "@@@@@@@"])
NAMES = channel_names(ObservationConfig())


def scene_env(mode: str = "lifelong", **obs) -> Environment:
    env = Environment(
        SCENE,
        3,
        mode=mode,
        starts=[[5, 4], [4, 1], [2, 6]],
        goals=[[1, 7], [7, 4], [5, 1]],
        observation=ObservationConfig(**obs),
    )
    s = env.state
    # Agent 1 entered the corridor L at A and heads to B: B (5, 3) is blocked.
    s.last_cells[1] = [3, 1]
    s.next_goals[:] = [[2, 2], [1, 1], [1, 4]]
    return env


def ch(obs, agent: int, name: str) -> np.ndarray:
    return obs.maps[agent, NAMES.index(name)]


def nonzero(a: np.ndarray) -> dict[tuple[int, int], float]:
    return {(int(r), int(c)): float(a[r, c]) for r, c in np.argwhere(a != 0)}


# ------------------------------------------------------------------------------ hand values


def test_shapes_and_names():
    obs = scene_env().observe()
    assert obs.maps.shape == (3, 11, 11, 11) and obs.maps.dtype == np.float32
    assert obs.goal_vector.shape == (3, 3) and obs.goal_vector.dtype == np.float32
    assert NAMES == [
        "agents",
        "own_goal",
        "others_goals",
        "obstacles",
        "path_length",
        "blocking",
        "delta_x",
        "delta_y",
        "pred_1",
        "pred_2",
        "pred_3",
    ]


def test_agents_goals_and_obstacles():
    obs = scene_env().observe()
    # Agent 0 at (5, 4) sees map (r, c) at (r, c + 1).
    assert nonzero(ch(obs, 0, "agents")) == {(5, 5): 1, (4, 2): 1, (2, 7): 1}
    assert nonzero(ch(obs, 0, "own_goal")) == {(1, 8): 1}
    assert nonzero(ch(obs, 0, "others_goals")) == {(7, 5): 1, (5, 2): 1}
    expect = np.ones((11, 11))
    expect[0:9, 1:10] = SCENE.obstacles
    assert (ch(obs, 0, "obstacles") == expect).all()
    # Agent 1 at (4, 1) sees map (r, c) at (r + 1, c + 4): agent 0's goal (1, 7) is off to the
    # right and is clamped to the edge.
    assert nonzero(ch(obs, 1, "agents")) == {(5, 5): 1, (6, 8): 1, (3, 10): 1}
    assert nonzero(ch(obs, 1, "own_goal")) == {(8, 8): 1}
    assert nonzero(ch(obs, 1, "others_goals")) == {(2, 10): 1, (6, 5): 1}
    o1 = ch(obs, 1, "obstacles")
    assert o1[0].all() and o1[:, :3].all() and o1[10].all()  # off the map above, left, below
    # Agent 2 at (2, 6) sees map (r, c) at (r + 3, c - 1): agent 1's goal (7, 4) at the bottom row.
    assert nonzero(ch(obs, 2, "others_goals")) == {(4, 6): 1, (10, 3): 1}
    assert nonzero(ch(obs, 2, "own_goal")) == {(8, 0): 1}


def test_path_length_dense_rank():
    obs = scene_env().observe()
    p = ch(obs, 0, "path_length")
    # Every free cell is in view and BFS layers are contiguous, so the rank is distance / 10.
    assert p[1, 8] == 0.0  # the goal
    assert p[5, 5] == pytest.approx(0.7)  # the agent itself, 7 moves away
    assert p[7, 5] == pytest.approx(0.9)  # the dead-end tip
    assert p[5, 2] == pytest.approx(1.0)  # (5, 1), the farthest cell
    assert p[5, 3] == pytest.approx(0.9)  # (5, 2): 9 moves round the bottom, 11 round the top
    assert (p[ch(obs, 0, "obstacles") == 1] == -1).all()
    assert ((p > 0) | (p == -1) | (p == 0)).all() and p.max() == 1.0


def test_path_length_rank_with_the_goal_out_of_view():
    g = Grid.from_strings(["." * 30])
    env = Environment(g, 1, starts=[[0, 2]], goals=[[0, 25]])
    p = env.observe().maps[0, 4]
    # Row 5 of the view holds the map row; map cols 0..7 are 25..18 moves from the goal: 8
    # distinct values ranked 8/8 .. 1/8.
    assert (p[np.arange(11) != 5] == -1).all()
    assert p[5, :3].tolist() == [-1.0] * 3  # off the map to the left
    np.testing.assert_allclose(p[5, 3:], np.arange(8, 0, -1) / 8)


def test_path_length_unreachable_is_minus_one():
    g = Grid.from_strings(["...@...", "...@..."])
    env = Environment(g, 1, starts=[[0, 1]], goals=[[1, 0]])
    p = env.observe().maps[0, 4]
    # Map (r, c) is at (r + 5, c + 4); the right room is unreachable.
    assert p[5:7, 8:11].tolist() == [[-1.0] * 3] * 2
    # Distances 1, 2, 3 in the left room rank 1/3, 2/3, 1.
    assert p[6, 4] == 0.0 and p[5, 5] == pytest.approx(2 / 3) and p[5, 6] == pytest.approx(1.0)


def test_corridor_channels():
    obs = scene_env().observe()
    # Agent 0 at the junction: the endpoints (5, 3) and (5, 5) and the dead end's (6, 4) are one
    # move away. B of L is blocked by agent 1; the dead end has zero deltas.
    assert nonzero(ch(obs, 0, "blocking")) == {(5, 4): 1}
    assert nonzero(ch(obs, 0, "delta_x")) == {(5, 4): 2, (5, 6): -2}
    assert nonzero(ch(obs, 0, "delta_y")) == {(5, 4): 2, (5, 6): 2}
    # Agent 1 is inside L: its own corridor is not shown, and nothing else is within 2 moves.
    for name in ("blocking", "delta_x", "delta_y"):
        assert not ch(obs, 1, name).any()
    # Agent 2 at (2, 6): R's endpoint (3, 7) is 2 moves away; (3, 1) is not shown.
    assert nonzero(ch(obs, 2, "blocking")) == {}
    assert nonzero(ch(obs, 2, "delta_x")) == {(6, 6): 2}
    assert nonzero(ch(obs, 2, "delta_y")) == {(6, 6): -2}


def test_corridor_channels_only_within_two_moves():
    env = scene_env()
    env.state.positions[2] = [2, 5]  # now 3 moves from (3, 7)
    obs = env.observe()
    for name in ("blocking", "delta_x", "delta_y"):
        assert not ch(obs, 2, name).any()


def test_dead_end_blocking_in_view():
    env = scene_env()
    s = env.state
    s.positions[2] = [7, 4]  # agent 2 stands at the dead end's tip
    s.last_cells[2] = [6, 4]
    obs = env.observe()
    assert nonzero(ch(obs, 0, "blocking")) == {(5, 4): 1, (6, 5): 1}


def test_goal_vector():
    obs = scene_env().observe()
    gv = obs.goal_vector
    np.testing.assert_allclose(gv[0], [0.6, -0.8, 5.0], rtol=1e-6)
    np.testing.assert_allclose(gv[1], [np.sqrt(0.5), np.sqrt(0.5), np.sqrt(18)], rtol=1e-6)
    m = np.sqrt(34)
    np.testing.assert_allclose(gv[2], [-5 / m, 3 / m, m], rtol=1e-6)
    far = Environment(Grid.from_strings(["." * 90]), 1, starts=[[0, 0]], goals=[[0, 80]])
    np.testing.assert_allclose(far.observe().goal_vector[0], [1.0, 0.0, 60.0])


def room_env(mode: str, positions, goals, next_goals=None) -> Environment:
    env = Environment(ROOM, len(positions), mode=mode, starts=positions, goals=goals)
    if next_goals is not None:
        env.state.next_goals[:] = next_goals
    return env


PRED_SCENE = {
    "positions": [[5, 5], [1, 1], [2, 4]],
    "goals": [[1, 5], [3, 3], [2, 5]],
    "next_goals": [[5, 1], [5, 1], [5, 1]],
}


def test_predictions_tied_successors_and_next_goal():
    env = room_env("lifelong", **PRED_SCENE)
    obs = env.observe()
    # Agent 0 at (5, 5) sees map (r, c) at (r, c). Its own path (4,5) (3,5) (2,5) is not shown.
    assert nonzero(ch(obs, 0, "pred_1")) == {(1, 2): 1, (2, 1): 1, (2, 5): 1}
    assert nonzero(ch(obs, 0, "pred_2")) == {(1, 3): 1, (2, 2): 1, (3, 1): 1, (3, 5): 1, (2, 4): 1}
    # Agent 2 reaches (2, 5) at step 1 and goes on toward its next goal (5, 1).
    assert nonzero(ch(obs, 0, "pred_3")) == {(2, 3): 2, (3, 2): 1, (4, 5): 1, (3, 4): 1}
    # Agent 1 at (1, 1) sees map (r, c) at (r + 4, c + 4) and does see agent 0's path.
    assert nonzero(ch(obs, 1, "pred_1")) == {(8, 9): 1, (6, 9): 1}


def test_predictions_in_oneshot_and_classic():
    env = room_env("oneshot", **PRED_SCENE)
    obs = env.observe()
    # Agent 2 vanishes on arrival.
    assert nonzero(ch(obs, 0, "pred_2")) == {(1, 3): 1, (2, 2): 1, (3, 1): 1}
    assert nonzero(ch(obs, 0, "pred_3")) == {(2, 3): 1, (3, 2): 1}
    env = room_env("classic", **PRED_SCENE)
    obs = env.observe()
    # Agent 2 stays on its goal.
    assert nonzero(ch(obs, 0, "pred_2")) == {(1, 3): 1, (2, 2): 1, (3, 1): 1, (2, 5): 1}
    assert nonzero(ch(obs, 0, "pred_3")) == {(2, 3): 1, (3, 2): 1, (2, 5): 1}


# One row of 14 cells. Agent 1 at (0, 6) stands outside agent 0's 11 x 11 view (columns -5..5),
# but its shortest path to (0, 2) enters it: (0, 5), (0, 4), (0, 3). Agent 2 at (0, 4), in view,
# heads for (0, 1): (0, 3), (0, 2), (0, 1). Agent 0 heads away, to (0, 13).
ROW = Grid.from_strings(["." * 14])
UNSEEN = {"starts": [[0, 0], [0, 6], [0, 4]], "goals": [[0, 13], [0, 2], [0, 1]]}


def row_env(**obs) -> Environment:
    return Environment(ROW, 3, mode="classic", observation=ObservationConfig(**obs), **UNSEEN)


def test_predictions_of_agents_out_of_view_all_or_visible():
    # Agent 0 sees cell (0, c) at (5, c + 5).
    every = row_env().observe()
    assert nonzero(ch(every, 0, "agents")) == {(5, 5): 1, (5, 9): 1}  # agent 1 is not seen
    assert nonzero(ch(every, 0, "pred_1")) == {(5, 10): 1, (5, 8): 1}
    assert nonzero(ch(every, 0, "pred_2")) == {(5, 9): 1, (5, 7): 1}
    assert nonzero(ch(every, 0, "pred_3")) == {(5, 8): 1, (5, 6): 1}
    seen = row_env(prediction_agents=PredictionAgents.visible).observe()
    assert nonzero(ch(seen, 0, "pred_1")) == {(5, 8): 1}
    assert nonzero(ch(seen, 0, "pred_2")) == {(5, 7): 1}
    assert nonzero(ch(seen, 0, "pred_3")) == {(5, 6): 1}
    # Agent 1 (view: columns 1..11) sees agent 2 only, though agent 0's path (0, 1), (0, 2),
    # (0, 3) enters its view; agent 2 (columns -1..9) sees both others.
    assert nonzero(ch(every, 1, "pred_1")) == {(5, 0): 1, (5, 2): 1}
    assert nonzero(ch(seen, 1, "pred_1")) == {(5, 2): 1}
    np.testing.assert_array_equal(every.maps[2], seen.maps[2])
    # Only the prediction maps differ.
    first = NAMES.index("pred_1")
    np.testing.assert_array_equal(every.maps[:, :first], seen.maps[:, :first])


def test_channel_selections():
    full = scene_env().observe()
    cfg = ObservationConfig(
        channels=["agents", "own_goal", "others_goals", "obstacles", "path_length", "predictions"]
    )
    no_corridor = scene_env(channels=cfg.channels).observe()
    assert no_corridor.maps.shape == (3, 8, 11, 11)
    keep = [0, 1, 2, 3, 4, 8, 9, 10]
    assert (no_corridor.maps == full.maps[:, keep]).all()
    primal1 = scene_env(channels=["agents", "own_goal", "others_goals", "obstacles"]).observe()
    assert primal1.maps.shape == (3, 4, 11, 11)
    assert (primal1.maps == full.maps[:, :4]).all()
    assert (primal1.goal_vector == full.goal_vector).all()
    # Any order and subset.
    odd = scene_env(channels=["delta_y", "agents"]).observe()
    assert (odd.maps[:, 0] == full.maps[:, 7]).all() and (odd.maps[:, 1] == full.maps[:, 0]).all()
    few = scene_env(n_pred=1).observe()
    assert few.maps.shape == (3, 9, 11, 11) and (few.maps == full.maps[:, :9]).all()


def test_inactive_agents_are_invisible():
    env = room_env("oneshot", **PRED_SCENE)
    env.state.active[1] = False
    obs = env.observe()
    assert not obs.maps[1].any() and not obs.goal_vector[1].any()
    assert nonzero(ch(obs, 0, "agents")) == {(5, 5): 1, (2, 4): 1}
    assert nonzero(ch(obs, 0, "pred_1")) == {(2, 5): 1}


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"channels": ["agents", "walls"]}, "observation.channels: unknown channel 'walls'"),
        ({"channels": ["agents", "agents"]}, "observation.channels: a channel appears twice"),
        ({"fov": 10}, "observation.fov=10"),
        ({"n_pred": 6}, "observation.n_pred=6"),
        ({"corridor_radius": -1}, "observation.corridor_radius=-1"),
        ({"prediction_agents": "near"}, "observation.prediction_agents='near'"),
    ],
)
def test_bad_observation_configs(kwargs, key):
    # The schema checks itself: a bad config never reaches an Observer.
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ObservationConfig(**kwargs)


# ------------------------------------------------------------------------------ reference


def bfs(grid: Grid, goal) -> np.ndarray:
    d = np.full(grid.shape, -1, dtype=np.int64)
    d[tuple(goal)] = 0
    q = deque([tuple(goal)])
    while q:
        r, c = q.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.height and 0 <= cc < grid.width and not grid.obstacles[rr, cc]:
                if d[rr, cc] < 0:
                    d[rr, cc] = d[r, c] + 1
                    q.append((rr, cc))
    return d


def predicted(grid, pos, goal, next_goal, mode, k) -> list[set]:
    """The cells single-agent shortest paths may put an agent on, 1..k steps ahead."""
    d, dn = bfs(grid, goal), bfs(grid, next_goal)
    d0 = d[tuple(pos)]
    cur, out = {tuple(pos)}, []
    for t in range(1, k + 1):
        nxt = set()
        if d0 < 0:
            nxt = cur
        elif t <= d0:
            field, want = d, d0 - t
        elif mode == Mode.lifelong:
            field, want = dn, dn[tuple(goal)] - (t - d0)
        elif mode == Mode.oneshot:
            out.append(set())
            cur = set()
            continue
        else:
            field, want = None, None
            nxt = cur
        if field is not None:
            for r, c in cur:
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < grid.height and 0 <= cc < grid.width and field[rr, cc] == want:
                        nxt.add((rr, cc))
            if not nxt:
                nxt = cur
        out.append(nxt)
        cur = nxt
    return out


def reference(env: Environment) -> np.ndarray:
    """Every channel of every agent, cell by cell, from the docstring of env/observation.py."""
    grid, s, cfg = env.grid, env.state, env.observation_cfg
    f, k, radius = cfg.fov, cfg.n_pred, cfg.corridor_radius
    p = f // 2
    cor = corridors(grid)
    block = blocking_map(grid, s)
    n = s.num_agents
    act = np.flatnonzero(s.active)
    where = {tuple(s.positions[j]): j for j in act}
    preds = {
        j: predicted(grid, s.positions[j], s.goals[j], s.next_goals[j], env.mode, k) for j in act
    }
    out = np.zeros((n, 8 + k, f, f))
    for i in act:
        r0, c0 = s.positions[i]
        others = [m for m in act if m != i]
        if cfg.prediction_agents == PredictionAgents.visible:
            others = [m for m in others if np.abs(s.positions[m] - s.positions[i]).max() <= p]
        d = bfs(grid, s.goals[i])
        raw = np.full((f, f), -1.0)
        for a in range(f):
            for b in range(f):
                r, c = r0 - p + a, c0 - p + b
                if not (0 <= r < grid.height and 0 <= c < grid.width):
                    out[i, 3, a, b] = 1
                    continue
                out[i, 3, a, b] = grid.obstacles[r, c]
                j = where.get((r, c))
                if j is not None:
                    out[i, 0, a, b] = 1
                    if j != i:
                        gr = min(max(s.goals[j][0] - r0, -p), p) + p
                        gc = min(max(s.goals[j][1] - c0, -p), p) + p
                        out[i, 2, gr, gc] = 1
                raw[a, b] = d[r, c]
                for t in range(k):
                    out[i, 8 + t, a, b] = sum((r, c) in preds[m][t] for m in others)
        ga, gb = s.goals[i][0] - r0 + p, s.goals[i][1] - c0 + p
        if 0 <= ga < f and 0 <= gb < f:
            out[i, 1, ga, gb] = 1
        distinct = sorted({v for v in raw.ravel() if v > 0})
        out[i, 4] = [[distinct.index(v) + 1 if v > 0 else v for v in rw] for rw in raw]
        out[i, 4][raw > 0] /= len(distinct)
        # Corridor channels at endpoints within `radius` moves, other corridors only.
        own = cor.corridor_id[r0, c0]
        near = bfs_limited(grid, (r0, c0), radius)
        for (r, c), _ in near.items():
            if (r, c) == (r0, c0) or not cor.is_endpoint[r, c] or cor.corridor_id[r, c] == own:
                continue
            a, b = r - r0 + p, c - c0 + p
            out[i, 5, a, b] = block[r, c]
            out[i, 6, a, b] = cor.delta_x[r, c]
            out[i, 7, a, b] = cor.delta_y[r, c]
    return out


def bfs_limited(grid, start, radius) -> dict:
    seen = {start: 0}
    q = deque([start])
    while q:
        r, c = q.popleft()
        if seen[(r, c)] == radius:
            continue
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.height and 0 <= cc < grid.width and not grid.obstacles[rr, cc]:
                if (rr, cc) not in seen:
                    seen[(rr, cc)] = seen[(r, c)] + 1
                    q.append((rr, cc))
    return seen


def test_reference_agrees_on_the_hand_scenes():
    for env in (scene_env(), room_env("lifelong", **PRED_SCENE), room_env("oneshot", **PRED_SCENE)):
        np.testing.assert_allclose(env.observe().maps, reference(env), atol=1e-6)
    for whose in PredictionAgents:
        env = row_env(prediction_agents=whose)
        np.testing.assert_allclose(env.observe().maps, reference(env), atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    mode=st.sampled_from(list(Mode)),
    n=st.integers(1, 24),
    steps=st.integers(0, 12),
    view=st.sampled_from([(11, 3, 2), (7, 2, 1), (13, 1, 3), (5, 0, 2)]),
    whose=st.sampled_from(list(PredictionAgents)),
)
def test_matches_reference_on_random_scenes(seed, mode, n, steps, view, whose):
    grid = generate_maze(14, 0.5, 6, seed=seed % 7)
    fov, n_pred, radius = view
    cfg = ObservationConfig(fov=fov, n_pred=n_pred, corridor_radius=radius, prediction_agents=whose)
    env = Environment(grid, n, mode=mode, seed=seed, max_steps=100, observation=cfg)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        if env.done:
            break
        m = env.valid_actions()
        env.step((rng.random(m.shape) * m + m).argmax(axis=1))
    np.testing.assert_allclose(env.observe().maps, reference(env), atol=1e-6)


@pytest.mark.parametrize(
    ("mode", "whose"),
    [*((m, PredictionAgents.all) for m in Mode), (Mode.lifelong, PredictionAgents.visible)],
)
def test_parallel_and_single_thread_rendering_agree(monkeypatch, mode, whose):
    # The reference tests use small teams, which render on one thread: large teams may take the
    # parallel path, which must give the same maps.
    grid = generate_maze(40, 0.4, 8, seed=3)
    obs = ObservationConfig(prediction_agents=whose)
    env = Environment(grid, 400, mode=mode, seed=1, observation=obs)
    rng = np.random.default_rng(0)
    for _ in range(15):
        m = env.valid_actions()
        env.step((rng.random(m.shape) * m + m).argmax(axis=1))
    before = numba.get_num_threads()
    monkeypatch.setattr(observation, "RENDER_THREADS", 1)
    serial = env.observe()
    monkeypatch.setattr(observation, "RENDER_THREADS", numba.config.NUMBA_NUM_THREADS)
    parallel = env.observe()
    assert numba.get_num_threads() == before
    assert (serial.maps == parallel.maps).all()
    assert (serial.goal_vector == parallel.goal_vector).all()
    assert serial.maps[env.state.active].any(axis=(1, 2, 3)).all()


@pytest.mark.parametrize("spread", [50, 100_000])
def test_path_length_ranks_match_a_sort_in_both_kernel_paths(spread):
    # 50: the counting pass; 100_000: a value range wider than the scratch space, the sorted path
    # (cells near in the view but far apart around walls).
    from primal2.env._render import _dense_rank

    rng = np.random.default_rng(7)
    raw = rng.integers(1, spread, size=(11, 11)).astype(np.int64)
    raw[rng.random((11, 11)) < 0.2] = -1
    raw[5, 5] = 0
    raw[0, 0] = raw[0, 1]  # ties share a rank
    out = np.zeros((11, 11), dtype=np.float32)
    _dense_rank(raw, out, np.empty(16 * 11 * 11, dtype=np.int64))
    distinct = np.unique(raw[raw > 0])
    want = np.where(raw > 0, (np.searchsorted(distinct, raw) + 1) / distinct.size, raw)
    np.testing.assert_allclose(out, want.astype(np.float32), rtol=0, atol=0)
