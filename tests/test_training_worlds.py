"""The generated training worlds (rooms and doors, random obstacles, random warehouse layouts)
and the team curriculum of primal2.env.randomization: exact small cases, properties of the
generators, determinism per (seed, episode index), and the config checks."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from helpers.config import compose_config
from hypothesis import given, settings
from hypothesis import strategies as st

from primal2.env.config import (
    ObstaclesEnvConfig,
    RoomsEnvConfig,
    TrainingWorldsConfig,
    WarehouseEnvConfig,
)
from primal2.env.factory import make_grid
from primal2.env.randomization import (
    TrainingWorld,
    generated_identity,
    team_size,
    team_upper,
    training_env,
    world_kind,
)
from primal2.errors import ConfigError
from primal2.world.obstacles import generate_obstacles
from primal2.world.rooms import generate_rooms, rooms_grid


# ------------------------------------------------------------------------------------- rooms
def test_rooms_grid_by_hand():
    # Four 2 x 2 rooms; doors: top-left to top-right (1 cell, lower), top-left to bottom-left
    # (2 cells), bottom-left to bottom-right (1 cell, upper). The top-right room is reached
    # only through the top-left one.
    g = rooms_grid(
        [2, 2],
        [2, 2],
        {((0, 0), (0, 1)): (1, 1), ((0, 0), (1, 0)): (0, 2), ((1, 0), (1, 1)): (0, 1)},
    )
    assert g.to_strings() == [
        "@@@@@@@",
        "@..@..@",
        "@.....@",
        "@..@@@@",
        "@.....@",
        "@..@..@",
        "@@@@@@@",
    ]
    assert g.num_components == 1


def test_rooms_grid_refuses_a_door_off_its_wall():
    with pytest.raises(ValueError, match="does not fit"):
        rooms_grid([2], [2, 2], {((0, 0), (0, 1)): (1, 2)})
    with pytest.raises(ValueError, match="not right or below neighbours"):
        rooms_grid([2, 2], [2, 2], {((0, 0), (1, 1)): (0, 1)})


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    h=st.integers(3, 40),
    w=st.integers(3, 40),
    room=st.tuples(st.integers(1, 8), st.integers(0, 6)),
    door=st.tuples(st.integers(1, 3), st.integers(0, 3)),
)
def test_rooms_are_connected_the_requested_size_and_seeded(seed, h, w, room, door):
    room_range, door_range = [room[0], room[0] + room[1]], [door[0], door[0] + door[1]]
    g = generate_rooms(h, w, room_range, door_range, seed)
    assert g.shape == (h, w)
    assert g.num_components == 1 and g.num_free > 0
    assert g.obstacles[0].all() and g.obstacles[-1].all()
    assert g.obstacles[:, 0].all() and g.obstacles[:, -1].all()
    # Rooms are the drawn sizes (a last one may take the remainder of the side).
    for sizes in (g.meta["rows"], g.meta["cols"]):
        assert all(room_range[0] <= s <= room_range[1] for s in sizes[:-1])
    again = generate_rooms(h, w, room_range, door_range, seed)
    assert np.array_equal(again.obstacles, g.obstacles)


# ------------------------------------------------------------------------------- obstacles
@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    density=st.floats(0.0, 0.95),
)
def test_random_obstacles_have_the_requested_fill_and_one_free_component(seed, h, w, density):
    g = generate_obstacles(h, w, density, seed)
    assert g.shape == (h, w)
    assert int(g.obstacles.sum()) == min(round(density * h * w), h * w - 1)
    assert g.num_components == 1
    assert np.array_equal(generate_obstacles(h, w, density, seed).obstacles, g.obstacles)


def test_random_obstacles_differ_by_seed():
    a, b = (generate_obstacles(20, 20, 0.2, s).obstacles for s in (1, 2))
    assert not np.array_equal(a, b)


# ------------------------------------------------------------------------------- the draws
MIXED = TrainingWorldsConfig(
    team_range=[4, 32],
    warehouse_fraction=0.1,
    warehouse_layout_fraction=0.3,
    rooms_fraction=0.2,
    obstacles_fraction=0.2,
)


def test_defaults_play_the_papers_mazes_only():
    worlds = TrainingWorldsConfig()
    assert {world_kind(worlds, 0, i) for i in range(200)} == {TrainingWorld.maze}
    assert generated_identity(worlds) == {}
    _, cfg = training_env(worlds, 0, 3, 16)
    assert cfg.kind.value == "maze"


def test_warehouse_fraction_draws_as_it_always_did():
    # The warehouse comes from the same draw as before the other kinds existed.
    worlds = TrainingWorldsConfig(warehouse_fraction=0.5)
    for i in range(100):
        u = np.random.default_rng(np.random.SeedSequence([7, i, 37])).random()
        assert (world_kind(worlds, 7, i) == TrainingWorld.warehouse) == (u < 0.5)


def test_the_fractions_split_the_episodes():
    kinds = Counter(world_kind(MIXED, 0, i) for i in range(2000))
    expected = {"warehouse": 0.1, "warehouse_layout": 0.3, "rooms": 0.2, "obstacles": 0.2}
    expected["maze"] = 0.2
    for kind, share in expected.items():
        assert abs(kinds[TrainingWorld(kind)] / 2000 - share) < 0.04, (kind, kinds)


@pytest.mark.parametrize(
    "kind, cfg_type",
    [
        (TrainingWorld.warehouse_layout, WarehouseEnvConfig),
        (TrainingWorld.rooms, RoomsEnvConfig),
        (TrainingWorld.obstacles, ObstaclesEnvConfig),
    ],
)
def test_generated_episodes_are_pure_functions_of_seed_and_index(kind, cfg_type):
    only = TrainingWorldsConfig(team_range=[4, 32], **{f"{kind.value}_fraction": 1.0})
    seen = []
    for index in range(6):
        env, cfg = training_env(only, 5, index, 16)
        again, cfg2 = training_env(only, 5, index, 16)
        assert isinstance(cfg, cfg_type) and cfg == cfg2
        assert np.array_equal(env.grid.obstacles, again.grid.obstacles)
        assert np.array_equal(env.state.positions, again.state.positions)
        assert env.grid.num_components >= 1
        assert env.num_agents <= int(only.max_fill * env.grid.num_free)
        seen.append(env.grid.obstacles.tobytes())
    assert len(set(seen)) == 6  # every episode its own world


def test_random_warehouse_layouts_follow_their_ranges():
    only = TrainingWorldsConfig(
        warehouse_layout_fraction=1.0,
        shelf_width_range=[3, 5],
        shelf_height_range=[2, 2],
        aisle_width_range=[2, 3],
        margin_range=[1, 2],
    )
    for index in range(10):
        _, cfg = training_env(only, 0, index, 8)
        assert 3 <= cfg.shelf_width <= 5 and cfg.shelf_height == 2
        assert 2 <= cfg.aisle_width <= 3 and 1 <= cfg.margin <= 2
        grid = make_grid(cfg)[0]
        assert grid.num_components == 1


# -------------------------------------------------------------------------------- curriculum
def test_team_curriculum_grows_the_upper_end_from_min_to_max():
    worlds = TrainingWorldsConfig(team_range=[8, 128], team_curriculum_episodes=100)
    assert [team_upper(worlds, i) for i in (0, 25, 50, 100, 1000)] == [8, 38, 68, 128, 128]
    assert team_size(worlds, 0, 0, 10**6) == 8  # [8, 8] at the start
    late = [team_size(worlds, 0, i, 10**6) for i in range(100, 300)]
    assert min(late) >= 8 and max(late) <= 128 and max(late) > 64
    mid = [team_size(worlds, 0, i, 10**6) for i in range(40, 60)]
    assert max(mid) <= team_upper(worlds, 59)


def test_no_curriculum_draws_as_before():
    worlds = TrainingWorldsConfig(team_range=[8, 128])
    for i in range(50):
        rng = np.random.default_rng(np.random.SeedSequence([3, i, 31]))
        n = round(float(np.exp(rng.uniform(np.log(8), np.log(128)))))
        assert team_size(worlds, 3, i, 10**6) == n


def test_the_identity_names_the_generated_worlds_only_when_on():
    ident = generated_identity(TrainingWorldsConfig(rooms_fraction=0.5, team_curriculum_episodes=9))
    assert ident == {
        "rooms_fraction": 0.5,
        "room_size_range": [3, 10],
        "door_width_range": [1, 3],
        "max_fill": 0.2,
        "team_curriculum_episodes": 9,
    }


# ----------------------------------------------------------------------------------- checks
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("learner.worlds.rooms_fraction=1.5", r"learner\.worlds\.rooms_fraction=1\.5 must be in"),
        (
            "learner.worlds.obstacles_fraction=-0.1",
            r"learner\.worlds\.obstacles_fraction=-0\.1 must be in",
        ),
        ("learner.worlds.room_size_range=[0,4]", r"learner\.worlds\.room_size_range=\[0, 4\]"),
        ("learner.worlds.door_width_range=[3,1]", r"learner\.worlds\.door_width_range"),
        ("learner.worlds.shelf_width_range=[2]", r"learner\.worlds\.shelf_width_range"),
        ("learner.worlds.margin_range=[-1,2]", r"learner\.worlds\.margin_range"),
        (
            "learner.worlds.obstacle_density_range=[0.1,1.0]",
            r"learner\.worlds\.obstacle_density_range",
        ),
        (
            "learner.worlds.team_curriculum_episodes=-5",
            r"learner\.worlds\.team_curriculum_episodes=-5 must be >= 0",
        ),
    ],
)
def test_bad_training_worlds_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message) as e:
        compose_config("learner=a3c", override)
    assert "\n" not in str(e.value)


def test_fractions_beyond_one_are_refused():
    with pytest.raises(
        ConfigError, match=r"learner\.worlds\.warehouse_fraction \+ .* must be <= 1"
    ):
        compose_config("learner.worlds.rooms_fraction=0.6", "learner.worlds.obstacles_fraction=0.6")
