"""A generated warehouse: rows of rectangular shelves separated by one-cell aisles.

The defaults rebuild moving.ai's ``warehouse-10-20-10-2-1`` cell for cell: 20 rows of 10 shelves,
each shelf 10 x 2 cells, 1-cell aisles, 25 free columns on each side and a wall border
(63 x 161 cells).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from primal2.errors import ConfigError
from primal2.world.grid import Grid


@dataclass(frozen=True)
class WarehouseLayout:
    """A warehouse's shelves and aisles; the defaults are moving.ai's warehouse-10-20-10-2-1.

    Attributes:
        shelf_width: cells per shelf along a row.
        shelf_height: cells per shelf across rows.
        shelves_per_row: shelves side by side.
        shelf_rows: rows of shelves.
        aisle_width: free cells between neighbouring shelves.
        margin: free columns left and right of the shelves.
        name: the world's name.
    """

    shelf_width: int = 10
    shelf_height: int = 2
    shelves_per_row: int = 10
    shelf_rows: int = 20
    aisle_width: int = 1
    margin: int = 25
    name: str = "warehouse-10-20-10-2-1"


def generate_warehouse(
    shelf_width: int = WarehouseLayout.shelf_width,
    shelf_height: int = WarehouseLayout.shelf_height,
    shelves_per_row: int = WarehouseLayout.shelves_per_row,
    shelf_rows: int = WarehouseLayout.shelf_rows,
    aisle_width: int = WarehouseLayout.aisle_width,
    margin: int = WarehouseLayout.margin,
    name: str = WarehouseLayout.name,
) -> Grid:
    """Build the warehouse grid; see the module docstring for the layout."""
    for key, v in (
        ("shelf_width", shelf_width),
        ("shelf_height", shelf_height),
        ("shelves_per_row", shelves_per_row),
        ("shelf_rows", shelf_rows),
        ("aisle_width", aisle_width),
    ):
        if v < 1:
            raise ConfigError(f"env.{key}={v} must be >= 1")
    if margin < 0:
        raise ConfigError(f"env.margin={margin} must be >= 0")
    h = 2 + aisle_width + shelf_rows * (shelf_height + aisle_width)
    w = 2 + 2 * margin + shelves_per_row * shelf_width + (shelves_per_row - 1) * aisle_width
    z = np.zeros((h, w), dtype=bool)
    z[0, :] = z[-1, :] = True
    z[:, 0] = z[:, -1] = True
    for i in range(shelf_rows):
        r0 = 1 + aisle_width + i * (shelf_height + aisle_width)
        for j in range(shelves_per_row):
            c0 = 1 + margin + j * (shelf_width + aisle_width)
            z[r0 : r0 + shelf_height, c0 : c0 + shelf_width] = True
    meta = {
        "shelf_width": shelf_width,
        "shelf_height": shelf_height,
        "shelves_per_row": shelves_per_row,
        "shelf_rows": shelf_rows,
        "aisle_width": aisle_width,
        "margin": margin,
        "obstacle_fraction": float(z.mean()),
    }
    return Grid(z, name=name, meta=meta)
