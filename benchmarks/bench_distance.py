"""BFS distance fields: the compiled BFS (numba) against SciPy's compiled ``shortest_path``.

Both compute full single-source fields on the same 163x163 maze (size 160, density 0.3, corridor
length 10), and on warehouse-10-20-10-2-1, in the same process and on one thread. Prints the
median milliseconds per field, of CPU time (which a busy, shared machine distorts less than the
wall clock), and the ratio: the figure that justifies the numba dependency.

    python benchmarks/bench_distance.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from primal2.world.distance import distance_fields
from primal2.world.maze import generate_maze
from primal2.world.warehouse import generate_warehouse


def adjacency(grid) -> tuple[csr_matrix, np.ndarray]:
    """The free cells' 4-neighbour graph, and the flat cell of each node."""
    free = grid.free_flat
    node = np.full(grid.num_cells, -1, dtype=np.int64)
    node[free] = np.arange(free.size)
    nb = grid.neighbors[free, 1:]
    ok = nb >= 0
    rows = np.repeat(np.arange(free.size), 4)[ok.ravel()]
    cols = node[nb[ok]]
    adj = csr_matrix((np.ones(rows.size), (rows, cols)), shape=(free.size, free.size))
    return adj, free


def median_ms_per_field(fn, sources: np.ndarray, reps: int) -> float:
    """Median CPU milliseconds per source of ``fn(sources)`` over ``reps`` runs."""
    times = []
    for _ in range(reps):
        t0 = time.process_time()
        fn(sources)
        times.append((time.process_time() - t0) / sources.size * 1e3)
    return float(np.median(times))


def bench(name: str, grid, n_sources: int, reps: int) -> None:
    rng = np.random.default_rng(0)
    df = distance_fields(grid)
    adj, free = adjacency(grid)
    pick = rng.choice(free.size, size=n_sources, replace=False)
    goals = free[pick]
    # Same answers first (unreachable marks differ: inf vs the table's sentinel).
    ours = df.compute(goals[:4])[:, free].astype(np.float64)
    ours[ours == df.unreachable] = np.inf
    ref = shortest_path(adj, unweighted=True, indices=pick[:4])
    assert (ours == ref).all(), "the two BFS disagree"
    compiled = median_ms_per_field(df.compute, goals, reps)
    scipy_ms = median_ms_per_field(
        lambda idx: shortest_path(adj, unweighted=True, indices=idx), pick, reps
    )
    scipy_one = median_ms_per_field(
        lambda idx: [shortest_path(adj, unweighted=True, indices=i) for i in idx], pick, reps
    )
    print(
        f"{name:<28} {grid.height}x{grid.width:<5} {grid.num_free:>7} "
        f"{compiled:>10.3f} {scipy_ms:>10.3f} {scipy_one:>10.3f} {scipy_ms / compiled:>8.1f}x"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sources and repetitions")
    args = ap.parse_args()
    n_sources, reps = (16, 3) if args.quick else (64, 7)
    maze = generate_maze(160, 0.3, 10, seed=0)
    distance_fields(maze).compute(maze.free_flat[:1])  # load the compiled kernel
    print(f"median CPU ms per BFS field over {reps} repetitions of {n_sources} sources")
    print(
        f"{'world':<28} {'cells':<9} {'free':>7} {'compiled':>10} {'scipy':>10} "
        f"{'scipy 1x1':>10} {'ratio':>9}"
    )
    bench("maze 160 / 0.3 / 10", maze, n_sources, reps)
    bench("warehouse-10-20-10-2-1", generate_warehouse(), n_sources, reps)
    print("scipy: one shortest_path call for all sources; scipy 1x1: one call per source;")
    print("ratio: scipy (batched) / compiled")


if __name__ == "__main__":
    main()
