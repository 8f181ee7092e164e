"""moving.ai ``.map`` / ``.scen`` reading and writing, on the shared benchmark maps and on fixtures."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from primal2.env.environment import Environment
from primal2.errors import ConfigError, MapFormatError
from primal2.world.grid import Grid
from primal2.world.movingai import read_map, read_scen, write_map, write_scen
from primal2.world.warehouse import generate_warehouse

FIXTURES = Path(__file__).parent / "fixtures"


def test_shared_warehouse_equals_generated(movingai_dir):
    g = read_map(movingai_dir / "warehouse-10-20-10-2-1.map")
    assert g.name == "warehouse-10-20-10-2-1"
    assert g.meta["map"].endswith("warehouse-10-20-10-2-1.map")
    assert (g.obstacles == generate_warehouse().obstacles).all()


def test_shared_scen_first_rows(movingai_dir):
    path = movingai_dir / "warehouse-10-20-10-2-1-random-1.scen"
    g = read_map(movingai_dir / "warehouse-10-20-10-2-1.map")
    rows = [ln.split("\t") for ln in path.read_text().splitlines()[1:]]
    for k in (1, 5, 64):
        starts, goals = read_scen(path, k, g)
        assert starts.shape == goals.shape == (k, 2) and starts.dtype == np.int64
        # x is the column and y the row.
        assert starts.tolist() == [[int(r[5]), int(r[4])] for r in rows[:k]]
        assert goals.tolist() == [[int(r[7]), int(r[6])] for r in rows[:k]]
        assert g.is_free(starts).all() and g.is_free(goals).all()
    assert read_scen(path, 1)[0].tolist() == [[57, 143]]


@pytest.mark.parametrize("name", ["maze-32-32-2", "maze-32-32-4", "random-32-32-20"])
def test_shared_maps_parse(movingai_dir, name):
    g = read_map(movingai_dir / f"{name}.map")
    assert g.shape == (32, 32) and g.num_free > 0
    starts, goals = read_scen(movingai_dir / f"{name}-random-1.scen", 32, g)
    env = Environment(g, 32, mode="oneshot", starts=starts, goals=goals)
    assert (env.state.positions == starts).all()


def test_fixture_map_and_scen():
    g = read_map(FIXTURES / "tiny.map")
    assert g.name == "tiny" and g.shape == (6, 8)
    assert g.to_strings() == [
        "@@@@@@@@",
        "@......@",
        "@.@@@@.@",
        "@.@..@.@",
        "@......@",
        "@@@@@@@@",
    ]
    starts, goals = read_scen(FIXTURES / "tiny.scen", 3, g)
    assert starts.tolist() == [[1, 1], [1, 6], [3, 3]]
    assert goals.tolist() == [[4, 6], [4, 1], [1, 4]]
    starts2, _ = read_scen(FIXTURES / "tiny.scen", 2, g)
    assert starts2.tolist() == [[1, 1], [1, 6]]


def test_crlf_and_other_blocked_characters():
    g = read_map(FIXTURES / "crlf.map")
    assert g.to_strings() == ["@@@@", "@.@@", "@@@@"]


def test_write_read_round_trip(tmp_path):
    g = read_map(FIXTURES / "tiny.map")
    write_map(g, tmp_path / "copy.map")
    back = read_map(tmp_path / "copy.map")
    assert (back.obstacles == g.obstacles).all() and back.name == "copy"
    starts = np.array([[1, 1], [3, 3]])
    goals = np.array([[4, 6], [1, 4]])
    write_scen(tmp_path / "copy.scen", g, starts, goals, map_name="copy.map")
    lines = (tmp_path / "copy.scen").read_text().splitlines()
    assert lines[0] == "version 1"
    f = lines[1].split("\t")
    assert f[1:8] == ["copy.map", "8", "6", "1", "1", "6", "4"]
    assert float(f[8]) == 8.0  # the 4-connected shortest path from (1, 1) to (4, 6)
    s2, g2 = read_scen(tmp_path / "copy.scen", 2, back)
    assert s2.tolist() == starts.tolist() and g2.tolist() == goals.tolist()


@pytest.mark.parametrize(
    ("name", "pattern"),
    [
        ("bad_header.map", r"bad_header\.map:2: bad header line 'heigth 3'"),
        ("ragged.map", r"ragged\.map:6: row has 5 cells, header says width 4 \(ragged rows\)"),
        ("unknown_char.map", r"unknown_char\.map:6: unknown character 'x' at row 1, col 2"),
        ("wrong_height.map", r"wrong_height\.map: header says height 4 but there are 3 rows"),
        ("missing.map", r"missing\.map: no such map file"),
    ],
)
def test_malformed_maps(name, pattern):
    with pytest.raises(MapFormatError, match=pattern) as info:
        read_map(FIXTURES / name)
    assert "\n" not in str(info.value)


def test_header_without_map_line(tmp_path):
    p = tmp_path / "nomap.map"
    p.write_text("type octile\nheight 2\nwidth 2\n")
    with pytest.raises(MapFormatError, match=r"nomap\.map: header has no 'map' line"):
        read_map(p)
    p.write_text("type octile\nheight x\nwidth 2\nmap\n..\n..\n")
    with pytest.raises(MapFormatError, match=r"nomap\.map: bad height 'x'"):
        read_map(p)


def test_malformed_scenarios(tmp_path):
    g = read_map(FIXTURES / "tiny.map")
    with pytest.raises(
        MapFormatError, match=r"short\.scen: has 1 scenario rows but env\.num_agents=3"
    ):
        read_scen(FIXTURES / "short.scen", 3, g)
    with pytest.raises(
        MapFormatError, match=r"start_in_wall\.scen:3: start \(x=2, y=2\) is in a wall of tiny"
    ):
        read_scen(FIXTURES / "start_in_wall.scen", 2, g)
    with pytest.raises(MapFormatError, match=r"bad_number\.scen:2: non-integer coordinates"):
        read_scen(FIXTURES / "bad_number.scen", 1, g)
    with pytest.raises(MapFormatError, match=r"nothere\.scen: no such scenario file"):
        read_scen(FIXTURES / "nothere.scen", 1, g)
    small = Grid.from_strings(["...."])
    with pytest.raises(MapFormatError, match=r"tiny\.scen:2: start \(x=1, y=1\) is off the map"):
        read_scen(write_rows(tmp_path / "tiny.scen", "tiny.map\t4\t1\t1\t1\t0\t0"), 1, small)


def write_rows(path: Path, *rows: str) -> Path:
    """Write a ``.scen`` of the given rows after a ``version 1`` line; a row is
    ``map\twidth\theight\tsx\tsy\tgx\tgy``."""
    path.write_text("version 1\n" + "".join(f"0\t{r}\t1.0\n" for r in rows))
    return path


def test_scen_for_another_map_size_names_the_file_and_line(tmp_path):
    g = read_map(FIXTURES / "tiny.map")
    # The coordinates fit the 8 x 6 map; the size columns say 9 x 6.
    rows = ("tiny.map\t8\t6\t1\t1\t6\t4", "tiny.map\t9\t6\t6\t1\t1\t4")
    scen = write_rows(tmp_path / "other_size.scen", *rows)
    with pytest.raises(
        MapFormatError,
        match=r"other_size\.scen:3: the row is for a map of width 9 and height 6, but tiny has "
        r"width 8 and height 6",
    ) as info:
        read_scen(scen, 2, g)
    assert "\n" not in str(info.value)
    assert read_scen(scen, 1, g)[0].tolist() == [[1, 1]]
    bad = write_rows(tmp_path / "bad_size.scen", "tiny.map\tx\t6\t1\t1\t6\t4")
    with pytest.raises(MapFormatError, match=r"bad_size\.scen:2: non-integer map width"):
        read_scen(bad, 1, g)


def test_scen_naming_another_map_warns_once(tmp_path):
    g = read_map(FIXTURES / "tiny.map")
    rows = ["maze-32-32-2.map\t8\t6\t1\t1\t6\t4", "maze-32-32-2.map\t8\t6\t6\t1\t1\t4"]
    scen = write_rows(tmp_path / "named.scen", *rows)
    with pytest.warns(UserWarning) as record:
        starts, _ = read_scen(scen, 2, g)
    assert starts.tolist() == [[1, 1], [1, 6]]
    assert len(record) == 1
    assert str(record[0].message) == (
        f"{scen}:2: the scenario names the map 'maze-32-32-2.map', but it is used with 'tiny.map'"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_scen(FIXTURES / "tiny.scen", 3, g)  # names tiny.map: no warning
        read_scen(scen, 2)  # no map to compare with


def test_scen_shared_start_and_unreachable_goal_name_the_file_line_and_x_y(tmp_path):
    g = read_map(FIXTURES / "tiny.map")
    rows = ["tiny.map\t8\t6\t1\t1\t6\t4", "tiny.map\t8\t6\t6\t1\t1\t4"]
    shared = write_rows(tmp_path / "shared.scen", *rows, "tiny.map\t8\t6\t1\t1\t4\t1")
    with pytest.raises(
        MapFormatError, match=r"shared\.scen:4: start \(x=1, y=1\) is also the start on line 2$"
    ):
        read_scen(shared, 3, g)
    # x = 4 (column), y = 0 (row): the goal is in the right half, the start in the left.
    (tmp_path / "halves.map").write_text("type octile\nheight 2\nwidth 5\nmap\n..@..\n..@..\n")
    halves = read_map(tmp_path / "halves.map")
    rows = ["halves.map\t5\t2\t0\t1\t1\t0", "halves.map\t5\t2\t1\t1\t4\t0"]
    apart = write_rows(tmp_path / "apart.scen", *rows)
    with pytest.raises(
        MapFormatError,
        match=r"apart\.scen:3: goal \(x=4, y=0\) is unreachable from the start \(x=1, y=1\) "
        r"on halves$",
    ):
        read_scen(apart, 2, halves)


def test_cli_refuses_a_scen_for_another_map_size(tmp_path):
    rows = ("tiny.map\t9\t7\t1\t1\t6\t4",)
    scen = write_rows(tmp_path / "big.scen", *rows)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=rollout",
            "env=movingai",
            f"env.map={FIXTURES / 'tiny.map'}",
            f"env.scen={scen}",
            "env.num_agents=1",
            "env.max_steps=2",
            f"hydra.run.dir={tmp_path}/run",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"error: {scen}:2: the row is for a map of width 9 and height 7, but tiny has width 8 "
        "and height 6"
    ]


def test_scenario_checked_by_environment():
    g = read_map(FIXTURES / "tiny.map")
    with pytest.raises(ConfigError, match=r"agent 1's start \(2, 2\) is not a free cell"):
        Environment(g, 2, starts=[[1, 1], [2, 2]], goals=[[4, 6], [4, 1]])
    with pytest.raises(ConfigError, match="two agents share a start cell"):
        Environment(g, 2, starts=[[1, 1], [1, 1]], goals=[[4, 6], [4, 1]])
    with pytest.raises(ConfigError, match=r"env\.num_agents=3"):
        Environment(g, 3, starts=[[1, 1], [1, 2]], goals=[[4, 6], [4, 1]])
    apart = Grid.from_strings(["..@..", "..@.."])
    with pytest.raises(ConfigError, match=r"agent 0's goal \(0, 4\) is unreachable"):
        Environment(apart, 1, starts=[[0, 0]], goals=[[0, 4]])
