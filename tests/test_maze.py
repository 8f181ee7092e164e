"""The PRIMAL2 maze generator and the warehouse generator."""

from __future__ import annotations

import numpy as np
import pytest

from primal2.errors import ConfigError
from primal2.world.maze import generate_maze, maze_side
from primal2.world.warehouse import generate_warehouse


@pytest.mark.parametrize(("size", "side"), [(1, 3), (10, 13), (11, 13), (20, 23), (160, 163)])
def test_side(size, side):
    assert maze_side(size) == side
    g = generate_maze(size, 0.3, 5, seed=0)
    assert g.shape == (side, side)


def test_seeded_determinism():
    a = generate_maze(30, 0.4, 8, seed=7)
    b = generate_maze(30, 0.4, 8, seed=7)
    c = generate_maze(30, 0.4, 8, seed=8)
    assert (a.obstacles == b.obstacles).all()
    assert (a.obstacles != c.obstacles).any()


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(("density", "length"), [(0.0, 1), (0.3, 1), (0.3, 10), (0.65, 20)])
def test_border_and_connectivity(seed, density, length):
    g = generate_maze(24, density, length, seed=seed)
    z = g.obstacles
    assert z[0].all() and z[-1].all() and z[:, 0].all() and z[:, -1].all()
    assert g.num_components == 1
    # Walls grow on the even lattice: cells with both coordinates odd are never blocked.
    assert not z[1::2, 1::2].any()


def test_empty_maze():
    g = generate_maze(6, 0.0, 3, seed=0)
    assert g.obstacles[1:-1, 1:-1].sum() == 0
    assert g.meta["interior_obstacle_fraction"] == 0.0


def test_meta_reports_real_fractions():
    g = generate_maze(40, 0.3, 10, seed=2)
    m = g.meta
    assert m["size"] == 40 and m["side"] == 43 and m["density"] == 0.3
    assert m["corridor_length"] == 10 and m["seed"] == 2 and m["go_straight"] == 0.8
    assert m["obstacle_fraction"] == pytest.approx(g.obstacles.mean())
    assert m["interior_obstacle_fraction"] == pytest.approx(g.obstacles[1:-1, 1:-1].mean())
    assert g.obstacle_fraction == m["obstacle_fraction"]


@pytest.mark.parametrize(("density", "low", "high"), [(0.3, 0.28, 0.34), (0.65, 0.37, 0.42)])
def test_nominal_density_versus_real(density, low, high):
    # The reference's figures: nominal 0.3 gives about 0.28-0.34 and 0.65 about 0.37-0.41, inside
    # the border.
    fr = [generate_maze(40, density, 10, s).meta["interior_obstacle_fraction"] for s in range(10)]
    assert low <= np.mean(fr) <= high
    assert all(low - 0.05 <= f <= high + 0.03 for f in fr)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"density": 1.0}, "env.density=1.0"),
        ({"density": -0.1}, "env.density=-0.1"),
        ({"size": 0}, "env.size=0"),
        ({"corridor_length": 0}, "env.corridor_length=0"),
        ({"go_straight": 1.5}, "env.go_straight=1.5"),
    ],
)
def test_bad_parameters(kwargs, key):
    args = {"size": 10, "density": 0.3, "corridor_length": 5, "seed": 0, **kwargs}
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        generate_maze(**args)


def test_warehouse_layout():
    g = generate_warehouse()
    assert g.shape == (63, 161) and g.name == "warehouse-10-20-10-2-1"
    z = g.obstacles
    # 20 x 10 shelves of 10 x 2 cells, plus the border.
    border = 2 * 161 + 2 * 61
    assert z.sum() == border + 20 * 10 * 20
    assert z[2:4, 26:36].all() and not z[1, 26:36].any() and not z[2:4, 36].any()
    assert not z[1:-1, 1:26].any() and not z[1:-1, 135:160].any()
    assert g.num_components == 1
    small = generate_warehouse(3, 1, 2, 2, 1, 1, name="w")
    assert small.to_strings() == [
        "@@@@@@@@@@@",
        "@.........@",
        "@.@@@.@@@.@",
        "@.........@",
        "@.@@@.@@@.@",
        "@.........@",
        "@@@@@@@@@@@",
    ]
    with pytest.raises(ConfigError, match=r"env\.shelf_width=0"):
        generate_warehouse(shelf_width=0)
    with pytest.raises(ConfigError, match=r"env\.margin=-1"):
        generate_warehouse(margin=-1)
