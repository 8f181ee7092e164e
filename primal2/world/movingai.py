"""Reading and writing the moving.ai MAPF benchmark formats.

``.map``: the header lines ``type octile``, ``height H``, ``width W``, ``map``, then H rows of W
characters, ``.``/``G`` free and ``@``/``O``/``T``/``S``/``W`` blocked.

``.scen``: a ``version 1`` line, then tab-separated rows ``bucket, map, width, height, start_x,
start_y, goal_x, goal_y, optimal_length`` with x = column and y = row. The length is octile
(8-connected). A team of k agents takes the first k rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from primal2.errors import MapFormatError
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

    Returns:
        ``(starts, goals)``, each ``(num_agents, 2)`` int64 in ``(row, col)``.

    Raises:
        MapFormatError: a missing file, a bad row, fewer rows than ``num_agents``, or (when
            ``grid`` is given) a start or goal off the map or in a wall, naming the file and line.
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
    for k, (lineno, line) in enumerate(body[:num_agents]):
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) < 8:
            raise MapFormatError(
                f"{path}:{lineno}: expected 9 tab-separated fields, got {len(parts)}"
            )
        try:
            sx, sy, gx, gy = (int(p) for p in parts[4:8])
        except ValueError:
            raise MapFormatError(f"{path}:{lineno}: non-integer coordinates in {line!r}") from None
        starts[k] = (sy, sx)
        goals[k] = (gy, gx)
        if grid is not None:
            for what, rc in (("start", starts[k]), ("goal", goals[k])):
                if not grid.is_free(rc):
                    raise MapFormatError(
                        f"{path}:{lineno}: {what} (x={rc[1]}, y={rc[0]}) is "
                        f"{'off the map' if not grid.in_bounds(rc) else 'in a wall'} of {grid.name}"
                    )
    return starts, goals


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
    dist = grid.distances.lookup(grid.flat(goals), grid.flat(starts)) if len(starts) else []
    lines = ["version 1"]
    for k in range(len(starts)):
        (sr, sc), (gr, gc) = starts[k], goals[k]
        lines.append(
            f"{k // 10}\t{map_name}\t{grid.width}\t{grid.height}\t{sc}\t{sr}\t{gc}\t{gr}\t{float(dist[k]):.8f}"
        )
    Path(path).write_text("\n".join(lines) + "\n")
