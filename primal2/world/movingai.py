"""Reading and writing the moving.ai MAPF benchmark formats.

``.map``: the header lines ``type octile``, ``height H``, ``width W``, ``map``, then H rows of W
characters, ``.``/``G`` free and ``@``/``O``/``T``/``S``/``W`` blocked.

``.scen``: a ``version 1`` line, then tab-separated rows ``bucket, map, width, height, start_x,
start_y, goal_x, goal_y, optimal_length`` with x = column and y = row. The length is octile
(8-connected). A team of k agents takes the first k rows.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from primal2.errors import MapFormatError
from primal2.world.distance import distance_fields
from primal2.world.grid import Grid


def read_map(path: str | Path) -> Grid:
    """Read a moving.ai ``.map`` file.

    Raises:
        MapFormatError: naming the file and line of a bad header, ragged rows or an unknown
            character, or a missing file.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise MapFormatError(f"{path}: no such map file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapFormatError(f"{path}: cannot read map file ({e})") from None
    header: dict[str, str] = {}
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        if line == "map":
            break
        parts = line.split()
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise MapFormatError(f"{path}:{i}: bad header line {line!r}")
        header[parts[0]] = parts[1]
    else:
        raise MapFormatError(f"{path}: header has no 'map' line")
    for key in ("height", "width"):
        if key not in header:
            raise MapFormatError(f"{path}: header lacks '{key}'")
        if not header[key].isdigit() or int(header[key]) < 1:
            raise MapFormatError(f"{path}: bad {key} {header[key]!r}")
    h, w = int(header["height"]), int(header["width"])
    rows = [ln.rstrip("\r\n") for ln in lines[i:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise MapFormatError(f"{path}: header says height {h} but there are {len(rows)} rows")
    for k, row in enumerate(rows):
        if len(row) != w:
            raise MapFormatError(
                f"{path}:{i + k + 1}: row has {len(row)} cells, header says width {w} (ragged rows)"
            )
    try:
        grid = Grid.from_strings(rows, name=path.stem, meta={"map": str(path)})
    except ValueError as e:
        msg = str(e)
        # from_strings reports "row r"; give the file line too.
        if "at row" in msg:
            r = int(msg.split("at row ")[1].split(",")[0])
            raise MapFormatError(f"{path}:{i + r + 1}: {msg}") from None
        raise MapFormatError(f"{path}: {msg}") from None
    return grid


def write_map(grid: Grid, path: str | Path) -> None:
    """Write ``grid`` as a moving.ai ``.map`` (``.`` free, ``@`` blocked)."""
    lines = ["type octile", f"height {grid.height}", f"width {grid.width}", "map"]
    lines += grid.to_strings()
    Path(path).write_text("\n".join(lines) + "\n")


def read_scen(
    path: str | Path, num_agents: int, grid: Grid | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Read the first ``num_agents`` rows of a ``.scen`` file.

    With ``grid`` (the map the scenario is for), every row's width and height columns must be the
    map's, each start and goal a free cell, no two starts the same, and each goal reachable from
    its start; a row naming another map file than ``grid``'s (``grid.meta["map"]``) gives one
    ``UserWarning``.

    Returns:
        ``(starts, goals)``, each ``(num_agents, 2)`` int64 in ``(row, col)``.

    Raises:
        MapFormatError: a missing file, a bad row, fewer rows than ``num_agents``, or (when
            ``grid`` is given) another map size, a start or goal off the map or in a wall, a
            shared start or an unreachable goal, naming the file and line (cells as the file's
            ``x`` = column and ``y`` = row).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise MapFormatError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapFormatError(f"{path}: cannot read scenario file ({e})") from None
    body = [(n + 1, ln) for n, ln in enumerate(lines) if ln.strip()]
    if body and body[0][1].strip().lower().startswith("version"):
        body = body[1:]
    if len(body) < num_agents:
        raise MapFormatError(
            f"{path}: has {len(body)} scenario rows but env.num_agents={num_agents}"
        )
    starts = np.zeros((num_agents, 2), dtype=np.int64)
    goals = np.zeros((num_agents, 2), dtype=np.int64)
    sizes = np.zeros((num_agents, 2), dtype=np.int64)  # (width, height) columns
    linenos = np.array([lineno for lineno, _ in body[:num_agents]], dtype=np.int64)
    map_names = []
    for k, (lineno, line) in enumerate(body[:num_agents]):
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) < 8:
            raise MapFormatError(
                f"{path}:{lineno}: expected 9 tab-separated fields, got {len(parts)}"
            )
        # OverflowError: a number too large for int64.
        try:
            sizes[k] = [int(p) for p in parts[2:4]]
        except (ValueError, OverflowError):
            raise MapFormatError(
                f"{path}:{lineno}: non-integer map width or height in {line!r}"
            ) from None
        try:
            sx, sy, gx, gy = (int(p) for p in parts[4:8])
            starts[k] = (sy, sx)
            goals[k] = (gy, gx)
        except (ValueError, OverflowError):
            raise MapFormatError(f"{path}:{lineno}: non-integer coordinates in {line!r}") from None
        map_names.append(parts[1].strip())
    if grid is not None:
        _check_scen(path, grid, starts, goals, sizes, linenos, map_names)
    return starts, goals


def _xy(rc: np.ndarray) -> str:
    """A ``(row, col)`` cell in the ``.scen`` file's own terms."""
    return f"(x={int(rc[1])}, y={int(rc[0])})"


def _check_scen(
    path: Path,
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    sizes: np.ndarray,
    linenos: np.ndarray,
    map_names: list[str],
) -> None:
    """Raise :class:`MapFormatError` at the first bad row (see :func:`read_scen`).

    ``starts``, ``goals``: ``(N, 2)`` ``(row, col)``; ``sizes``: ``(N, 2)`` the rows' (width,
    height) columns; ``linenos``: ``(N,)`` each row's line in the file.
    """
    other = np.flatnonzero((sizes != (grid.width, grid.height)).any(axis=1))
    if other.size:
        k = other[0]
        raise MapFormatError(
            f"{path}:{linenos[k]}: the row is for a map of width {sizes[k, 0]} and height "
            f"{sizes[k, 1]}, but {grid.name} has width {grid.width} and height {grid.height}"
        )
    start_ok, goal_ok = grid.is_free(starts), grid.is_free(goals)
    bad = np.flatnonzero(~(start_ok & goal_ok))
    if bad.size:
        k = bad[0]
        what, rc = ("start", starts[k]) if not start_ok[k] else ("goal", goals[k])
        where = "off the map" if not grid.in_bounds(rc) else "in a wall"
        raise MapFormatError(f"{path}:{linenos[k]}: {what} {_xy(rc)} is {where} of {grid.name}")
    flat = grid.flat(starts)
    _, first = np.unique(flat, return_index=True)
    repeated = np.setdiff1d(np.arange(flat.size), first)
    if repeated.size:
        k = repeated[0]
        earlier = np.flatnonzero(flat == flat[k])[0]
        raise MapFormatError(
            f"{path}:{linenos[k]}: start {_xy(starts[k])} is also the start on line "
            f"{linenos[earlier]}"
        )
    comp = grid.components
    apart = np.flatnonzero(comp[starts[:, 0], starts[:, 1]] != comp[goals[:, 0], goals[:, 1]])
    if apart.size:
        k = apart[0]
        raise MapFormatError(
            f"{path}:{linenos[k]}: goal {_xy(goals[k])} is unreachable from the start "
            f"{_xy(starts[k])} on {grid.name}"
        )
    map_file = grid.meta.get("map")
    if map_file is not None:
        named = [k for k, m in enumerate(map_names) if Path(m).name != Path(map_file).name]
        if named:
            k = named[0]
            warnings.warn(
                f"{path}:{linenos[k]}: the scenario names the map {map_names[k]!r}, but it is "
                f"used with {Path(map_file).name!r}",
                UserWarning,
                stacklevel=3,
            )


def write_scen(
    path: str | Path,
    grid: Grid,
    starts: np.ndarray,
    goals: np.ndarray,
    map_name: str | None = None,
) -> None:
    """Write starts and goals ``(N, 2)`` ``(row, col)`` as a moving.ai ``.scen``.

    The optimal-length column holds the 4-connected shortest-path length (moving.ai files hold the
    octile one; nothing in primal2 reads that column).
    """
    map_name = map_name or f"{grid.name}.map"
    starts = np.asarray(starts)
    goals = np.asarray(goals)
    dist = distance_fields(grid).lookup(grid.flat(goals), grid.flat(starts)) if len(starts) else []
    lines = ["version 1"]
    for k in range(len(starts)):
        (sr, sc), (gr, gc) = starts[k], goals[k]
        lines.append(
            f"{k // 10}\t{map_name}\t{grid.width}\t{grid.height}\t{sc}\t{sr}\t{gc}\t{gr}\t{float(dist[k]):.8f}"
        )
    Path(path).write_text("\n".join(lines) + "\n")
