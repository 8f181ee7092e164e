"""Report tables and plots of evaluation results (``task=report path=DIR``).

Every ``results.jsonl`` under a run or multirun dir is read (a record per planner and scenario;
the last one wins where a scenario was run twice). Written into the dir:

- ``report.md``: all tables in Markdown;
- ``table1.csv``: the layout of the paper's Table I, per suite and mode: one row per planner,
  one column per map type and team-size bin (4-64 / 128-512 / 1024-2048). Lifelong cells hold
  the mean throughput, "-" where every episode timed out; one-shot cells the success rate at
  100 % and at 95 % of the team (``success`` / ``success_95`` rows);
- ``cells.csv``: one row per suite, mode, world, team size and planner, with every aggregate of
  :class:`primal2.eval.metrics.CellStats`;
- PNG plots like the paper's figures, per suite and mode, one panel per world:
  ``SUITE_MODE_throughput.png`` (lifelong; the paper's Fig. 6), ``SUITE_MODE_success.png`` and
  ``SUITE_MODE_path_length.png`` (one-shot: success with solid 100 % and dashed 95 % lines, and
  the mean path length per agent of the successful episodes, sum of costs over team size; the
  paper's Fig. 5) and ``SUITE_MODE_planning_time.png`` (mean planning time per step, log scale).
  A team size where every episode timed out leaves a gap in the line, as in the paper;
- ``SUITE_MODE_throughput_mean.png`` (lifelong) or ``SUITE_MODE_success_mean.png`` (one-shot): one
  panel, each planner's mean over the worlds where it has a value at that team size (the
  paper's Fig. 7, "averaged over all worlds"), with the number of worlds per team size in the
  title;
- with ``baseline=LABEL`` (``task.baseline``), ``relative.csv``: each lifelong cell's throughput
  over the baseline's in the same suite, world and team size (``ratio``), and in ``report.md`` a
  table per suite with, per planner, the mean ratio of each world (over its team sizes), the
  mean over every cell and the lowest cell. A cell that the baseline or the planner lacks, or
  where either timed out in every episode, has no ratio ("-") and is left out of the means.
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

from primal2.errors import ConfigError
from primal2.eval.metrics import CellStats, aggregate
from primal2.eval.runner import RESULTS_NAME, ResultsFile
from primal2.progress import Progress

NO_DATA = ""
TIMED_OUT = "-"


#: Seconds before the report shows its progress: a small one prints only its tables.
PROGRESS_DELAY = 2.0


def load_results(path: str | Path, progress: bool = False) -> list[dict]:
    """The records of every ``results.jsonl`` at or under ``path`` (a file or a folder).

    Args:
        path: a results file, or a run or multirun dir.
        progress: show the files read and the records so far on stderr.

    Raises:
        ConfigError: a missing path, or no results under it.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"path={path}: no such file or folder")
    files = [path] if path.is_file() else sorted(path.rglob(RESULTS_NAME))
    if not files:
        raise ConfigError(f"path={path}: no {RESULTS_NAME} under it (run task=evaluate first)")
    latest: dict[tuple, dict] = {}
    with Progress(
        len(files), "report: reading", "file", enabled=progress, delay=PROGRESS_DELAY
    ) as bar:
        for f in files:
            for r in ResultsFile(f).load():
                latest[(r.get("label"), r.get("scenario"))] = r
            bar.update(1, records=len(latest))
    return list(latest.values())


def world_label(params: dict) -> str:
    """A world's name in tables: ``maze-s20-d0.3-c10`` for a generated maze, else the map."""
    if params.get("world") == "maze":
        return f"maze-s{params['size']}-d{params['density']:g}-c{params['corridor_length']}"
    return str(params.get("map"))


#: The team-size bins of the paper's Table I, as "lo-hi" (inclusive).
TABLE1_BINS: tuple[str, ...] = ("4-64", "128-512", "1024-2048")


def parse_bins(bins: Iterable[str]) -> list[tuple[int, int, str]]:
    """``["4-64", ...]`` as ``(lo, hi, label)``, inclusive.

    Raises:
        ConfigError: a bin that is not ``lo-hi`` with ``lo <= hi``.
    """
    out = []
    for b in bins:
        try:
            lo, hi = (int(x) for x in str(b).split("-"))
        except ValueError:
            raise ConfigError(f"task.bins: {b!r} is not 'lo-hi' (e.g. 4-64)") from None
        if lo > hi:
            raise ConfigError(f"task.bins: {b!r} has lo > hi")
        out.append((lo, hi, str(b)))
    return out


# ----------------------------------------------------------------------------------- tables
def _fmt(v: float | None, digits: int = 2) -> str:
    return NO_DATA if v is None else f"{v:.{digits}f}"


def _fmt_time(v: float | None) -> str:
    """Seconds as milliseconds, three significant digits (whole ones from 100 ms)."""
    if v is None:
        return NO_DATA
    ms = v * 1e3
    return f"{ms:.0f}" if ms >= 100 else f"{ms:.3g}"


def throughput_cell(stats: CellStats) -> str:
    """A throughput as the paper prints it: "-" when every episode timed out."""
    if stats.episodes == 0:
        return NO_DATA
    return TIMED_OUT if stats.all_timed_out else _fmt(stats.throughput)


def cell_rows(records: list[dict]) -> list[dict]:
    """One row per (suite, mode, world, team size, planner), sorted; values as printed."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        p = r["params"]
        key = (p.get("suite", ""), p["mode"], world_label(p), int(p["num_agents"]), r["label"])
        groups[key].append(r)
    rows = []
    for (suite, mode, world, n, label), rs in sorted(groups.items()):
        st = aggregate([r["metrics"] for r in rs])
        oneshot = mode != "lifelong"
        rows.append(
            {
                "suite": suite,
                "mode": mode,
                "world": world,
                "map_type": rs[0]["params"].get("map_type", ""),
                "num_agents": n,
                "planner": label,
                "episodes": st.episodes,
                "timeouts": st.timeouts,
                "throughput": throughput_cell(st),
                "success": _fmt(st.success) if oneshot else NO_DATA,
                "success_95": _fmt(st.success_95) if oneshot else NO_DATA,
                "makespan": _fmt(st.makespan, 1) if oneshot else NO_DATA,
                "sum_of_costs": _fmt(st.sum_of_costs, 1) if oneshot else NO_DATA,
                "mean_step_ms": _fmt_time(st.mean_step_seconds),
                "max_step_ms": _fmt_time(st.max_step_seconds),
                "collision_rate": _fmt(st.collision_rate, 3),
            }
        )
    return rows


def table1_rows(records: list[dict], bins: list[tuple[int, int, str]]) -> list[dict]:
    """The paper's Table I layout (see the module docstring), one row per suite, mode, metric
    and planner; columns ``MAPTYPE (lo-hi)``."""
    groups: dict[tuple, dict[tuple, list[dict]]] = defaultdict(lambda: defaultdict(list))
    map_types: dict[tuple, list[str]] = defaultdict(list)
    for r in records:
        p = r["params"]
        n = int(p["num_agents"])
        b = next((label for lo, hi, label in bins if lo <= n <= hi), None)
        if b is None:
            continue
        sm = (p.get("suite", ""), p["mode"])
        mt = p.get("map_type", "")
        if mt not in map_types[sm]:
            map_types[sm].append(mt)
        groups[(*sm, r["label"])][(mt, b)].append(r["metrics"])
    rows = []
    for suite, mode, label in sorted(groups):
        cols = [(mt, b) for mt in sorted(map_types[(suite, mode)]) for _, _, b in bins]
        metrics = ["throughput"] if mode == "lifelong" else ["success", "success_95"]
        for metric in metrics:
            row = {"suite": suite, "mode": mode, "metric": metric, "planner": label}
            for mt, b in cols:
                st = aggregate(groups[(suite, mode, label)].get((mt, b), []))
                if metric == "throughput":
                    row[f"{mt} ({b})"] = throughput_cell(st)
                else:
                    row[f"{mt} ({b})"] = _fmt(getattr(st, metric))
            rows.append(row)
    return rows


def relative_rows(records: list[dict], baseline: str) -> list[dict]:
    """Each lifelong cell's throughput over ``baseline``'s (a label) in the same suite, world and
    team size: one row per (suite, world, team size, planner other than the baseline), sorted,
    with ``ratio`` a float, or None where either cell has no throughput.

    Raises:
        ConfigError: ``baseline`` has no lifelong record, naming the labels there are.
    """
    series = {suite: ws for (suite, mode), ws in _series(records).items() if mode == "lifelong"}
    labels = sorted(
        {label for ws in series.values() for by_label in ws.values() for label in by_label}
    )
    if baseline not in labels:
        raise ConfigError(
            f"task.baseline={baseline}: no lifelong results of it (the planners there are: "
            f"{labels})"
        )

    def value(st: CellStats | None) -> float | None:
        if st is None or st.all_timed_out or st.throughput is None:
            return None
        return float(st.throughput)

    rows = []
    for suite, worlds in sorted(series.items()):
        for world, by_label in sorted(worlds.items()):
            base = by_label.get(baseline, {})
            for n in sorted({n for by_n in by_label.values() for n in by_n}):
                b = value(base.get(n))
                for label in labels:
                    if label == baseline or n not in by_label.get(label, {}):
                        continue
                    v = value(by_label[label][n])
                    ratio = v / b if v is not None and b else None
                    rows.append(
                        {
                            "suite": suite,
                            "world": world,
                            "num_agents": n,
                            "planner": label,
                            "ratio": ratio,
                        }
                    )
    return rows


def relative_summary(rows: list[dict]) -> dict[str, list[dict]]:
    """``{suite: rows}`` of :func:`relative_rows`' ratios, one row per planner: the mean ratio of
    each world over its team sizes, ``mean`` over every cell with a ratio, ``min`` (the lowest
    cell) and ``cells`` (how many have one); values as printed ("-": no ratio)."""
    by: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    worlds: dict[str, list[str]] = defaultdict(list)
    for r in rows:
        if r["world"] not in worlds[r["suite"]]:
            worlds[r["suite"]].append(r["world"])
        # A world the planner ran is a column even where it has no ratio ("-").
        ratios = by[r["suite"]][r["planner"]][r["world"]]
        if r["ratio"] is not None:
            ratios.append(r["ratio"])
    out: dict[str, list[dict]] = {}
    for suite, by_planner in sorted(by.items()):
        table = []
        for label, by_world in sorted(by_planner.items()):
            row: dict = {"planner": label}
            every: list[float] = []
            for w in worlds[suite]:
                vs = by_world.get(w, [])
                row[w] = _fmt(sum(vs) / len(vs)) if vs else TIMED_OUT
                every += vs
            row["mean"] = _fmt(sum(every) / len(every)) if every else TIMED_OUT
            row["min"] = _fmt(min(every)) if every else TIMED_OUT
            row["cells"] = len(every)
            table.append(row)
        out[suite] = table
    return out


def markdown_table(rows: list[dict], columns: list[str] | None = None) -> str:
    """A Markdown table of ``rows`` (``columns``: default, the keys of the first row)."""
    if not rows:
        return "(no results)\n"
    columns = columns or list(rows[0])
    lines = [
        "| " + " | ".join(columns) + " |",
        "|" + "|".join("---" for _ in columns) + "|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c, NO_DATA)) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def csv_text(rows: list[dict]) -> str:
    """CSV of ``rows``, with the union of their keys as the header (first-seen order)."""
    columns: list[str] = []
    for r in rows:
        columns += [k for k in r if k not in columns]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, restval=NO_DATA, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _by_suite(rows: list[dict]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        out[(r["suite"], r["mode"])].append(r)
    return out


def render_markdown(
    records: list[dict],
    bins: list[tuple[int, int, str]],
    baseline: str | None = None,
    ratios: list[dict] | None = None,
) -> str:
    """``report.md``: per suite and mode, the Table I layout and the per-cell table; with
    ``baseline``, per lifelong suite the throughput relative to it (:func:`relative_summary` of
    ``ratios``, default :func:`relative_rows`)."""
    relative = {}
    if baseline:
        relative = relative_summary(
            ratios if ratios is not None else relative_rows(records, baseline)
        )
    cells = _by_suite(cell_rows(records))
    t1 = _by_suite(table1_rows(records, bins))
    parts = ["# Evaluation report\n"]
    for suite, mode in sorted(cells):
        parts.append(f"\n## {suite} ({mode})\n")
        rows = [
            {k: v for k, v in r.items() if k not in ("suite", "mode")} for r in t1[(suite, mode)]
        ]
        if mode == "lifelong":
            parts.append(
                '\nThroughput by map type and team size ("-": every episode timed out)\n\n'
            )
        else:
            parts.append("\nSuccess rate (all agents / 95 % of them) by map type and team size\n\n")
        parts.append(markdown_table(rows))
        if mode == "lifelong" and suite in relative:
            parts.append(
                f"\nThroughput over {baseline}'s in the same cells: per world the mean over its "
                "team sizes, then the mean over every cell and the lowest cell "
                '("-": no ratio, a cell missing or timed out)\n\n'
            )
            parts.append(markdown_table(relative[suite]))
        keep = ["world", "num_agents", "planner", "episodes", "timeouts"]
        if mode == "lifelong":
            keep += ["throughput"]
        else:
            keep += ["success", "success_95", "makespan", "sum_of_costs"]
        keep += ["mean_step_ms", "max_step_ms", "collision_rate"]
        parts.append(
            "\nPer cell (planning times in ms per step; collision_rate: moves that collided per "
            "agent-step)\n\n"
        )
        parts.append(markdown_table(cells[(suite, mode)], keep))
    return "".join(parts)


# ----------------------------------------------------------------------------------- plots
def _series(records: list[dict]) -> dict[tuple, dict[str, dict[int, CellStats]]]:
    """``{(suite, mode): {world: {label: {num_agents: CellStats}}}}``."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        p = r["params"]
        key = (p.get("suite", ""), p["mode"], world_label(p), r["label"], int(p["num_agents"]))
        groups[key].append(r["metrics"])
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for (suite, mode, world, label, n), ms in groups.items():
        out[(suite, mode)][world][label][n] = aggregate(ms)
    return out


def mean_over_worlds(
    worlds: dict[str, dict[str, dict[int, CellStats]]], attr: str
) -> dict[str, dict[int, float]]:
    """``{label: {num_agents: mean}}``: each planner's mean of ``attr`` over the worlds where it has
    a value at that team size (a cell where every episode timed out has none)."""
    values: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for by_label in worlds.values():
        for label, by_n in by_label.items():
            for n, st in by_n.items():
                v = getattr(st, attr)
                if v is not None and not st.all_timed_out:
                    values[label][n].append(float(v))
    return {
        label: {n: sum(vs) / len(vs) for n, vs in sorted(by_n.items())}
        for label, by_n in sorted(values.items())
    }


def _team_axis(ax, sizes: list[int]) -> None:
    ax.set_xscale("log", base=2)
    ax.set_xticks(sizes, [str(n) for n in sizes], minor=False)
    ax.minorticks_off()
    ax.tick_params(axis="x", labelsize=8, labelrotation=45 if len(sizes) > 7 else 0)
    ax.set_xlabel("team size")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # a panel where every episode timed out has no line
        ax.legend(fontsize=7)


def _plot_mean(fig, worlds: dict, mode: str) -> None:
    """One panel: each planner's mean over the worlds (throughput, or success at 100 % / 95 %)."""
    ax = fig.subplots()
    attrs = (
        [("throughput", "o-", "")]
        if mode == "lifelong"
        else [("success", "o-", ""), ("success_95", "s--", " 95 %")]
    )
    for attr, style, suffix in attrs:
        for i, (label, by_n) in enumerate(mean_over_worlds(worlds, attr).items()):
            ns = sorted(by_n)
            ax.plot(ns, [by_n[n] for n in ns], style, color=f"C{i % 10}", label=label + suffix)
    if mode == "lifelong":
        ax.set_ylabel("mean throughput (goals / step)")
    else:
        ax.set_ylabel("mean success rate")
        ax.set_ylim(-0.05, 1.05)
    sizes = sorted({n for w in worlds.values() for by_n in w.values() for n in by_n})
    # worlds per team size (the suites leave large teams out of small worlds)
    counts = [sum(any(n in by_n for by_n in w.values()) for w in worlds.values()) for n in sizes]
    lo, hi = min(counts, default=0), max(counts, default=0)
    span = f"{lo}" if lo == hi else f"{lo}-{hi}"
    ax.set_title(f"mean over {span} worlds per team size", fontsize=9)
    _team_axis(ax, sizes)


def _plot_worlds(fig, worlds: dict, kind: str) -> None:
    """One panel per world: ``kind`` (throughput, success, path_length or planning_time)
    against team size, a line per planner."""
    names = sorted(worlds)
    ncols = min(3, len(names))
    nrows = -(-len(names) // ncols)
    fig.set_size_inches(4.2 * ncols, 3.2 * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, world in zip(axes, names, strict=False):
        for i, (label, by_n) in enumerate(sorted(worlds[world].items())):
            ns = sorted(by_n)
            color = f"C{i % 10}"
            if kind == "throughput":
                ys = [
                    float("nan") if by_n[n].throughput is None else by_n[n].throughput for n in ns
                ]
                ax.plot(ns, ys, "o-", color=color, label=label)
                ax.set_ylabel("throughput (goals / step)")
            elif kind == "success":
                for attr, style, suffix in (
                    ("success", "o-", ""),
                    ("success_95", "s--", " 95 %"),
                ):
                    ys = [getattr(by_n[n], attr) for n in ns]
                    ys = [float("nan") if y is None else y for y in ys]
                    ax.plot(ns, ys, style, color=color, label=label + suffix)
                ax.set_ylabel("success rate")
                ax.set_ylim(-0.05, 1.05)
            elif kind == "path_length":
                ys = [
                    float("nan") if by_n[n].sum_of_costs is None else by_n[n].sum_of_costs / n
                    for n in ns
                ]
                ax.plot(ns, ys, "o-", color=color, label=label)
                ax.set_ylabel("path length per agent (steps)")
            else:
                ys = [
                    float("nan")
                    if by_n[n].mean_step_seconds is None or by_n[n].all_timed_out
                    else max(by_n[n].mean_step_seconds, 1e-7)
                    for n in ns
                ]
                ax.plot(ns, ys, "o-", color=color, label=label)
                ax.set_yscale("log")
                ax.set_ylabel("planning time per step (s)")
        ax.set_title(world, fontsize=9)
        _team_axis(ax, sorted({n for by_n in worlds[world].values() for n in by_n}))
    for ax in axes[len(names) :]:
        ax.set_visible(False)


def plot_figures(records: list[dict], out_dir: str | Path, progress: bool = False) -> list[Path]:
    """Draw the PNG figures (see the module docstring) into ``out_dir``; returns their paths.
    ``progress`` shows the figures drawn on stderr."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    written = []
    jobs = [
        (suite, mode, worlds, kind)
        for (suite, mode), worlds in sorted(_series(records).items())
        for kind in (
            ("throughput", "throughput_mean", "planning_time")
            if mode == "lifelong"
            else ("success", "success_mean", "path_length", "planning_time")
        )
    ]
    bar = Progress(len(jobs), "report: plotting", "figure", enabled=progress, delay=PROGRESS_DELAY)
    with bar:
        for suite, mode, worlds, kind in jobs:
            fig = Figure(figsize=(5.0, 3.6), layout="constrained")
            FigureCanvasAgg(fig)
            if kind.endswith("_mean"):
                _plot_mean(fig, worlds, mode)
            else:
                _plot_worlds(fig, worlds, kind)
            fig.suptitle(f"{suite} ({mode})")
            path = out_dir / f"{_safe(suite)}_{mode}_{kind}.png"
            fig.savefig(path, dpi=100)
            written.append(path)
            bar.update(1)
    return written


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "suite"


# ----------------------------------------------------------------------------------- all
def write_report(
    path: str | Path,
    records: list[dict] | None = None,
    bins: Iterable[str] = TABLE1_BINS,
    plots: bool = True,
    progress: bool = False,
    baseline: str | None = None,
) -> dict:
    """Write ``report.md``, ``table1.csv``, ``cells.csv`` and the plots into ``path``.

    Args:
        path: a run or multirun dir.
        records: the results (default: every ``results.jsonl`` under ``path``).
        bins: the team-size bins of the Table I layout.
        plots: also draw the PNG figures.
        progress: show the results files read and the figures drawn on stderr.
        baseline: a planner's label: also write ``relative.csv`` and the tables of throughput
            relative to it (:func:`relative_rows`).

    Returns:
        ``{"report", "table1", "cells", "plots"}`` (and ``"relative"`` with a baseline): the
        written paths (as strings), and ``"markdown"``: the report's text.

    Raises:
        ConfigError: ``baseline`` has no lifelong results; nothing is written then.
    """
    path = Path(path)
    if records is None:
        records = load_results(path, progress=progress)
    parsed = parse_bins(bins)
    ratios = relative_rows(records, baseline) if baseline else None
    md = render_markdown(records, parsed, baseline, ratios)
    out = {
        "report": path / "report.md",
        "table1": path / "table1.csv",
        "cells": path / "cells.csv",
    }
    out["report"].write_text(md)
    out["table1"].write_text(csv_text(table1_rows(records, parsed)))
    out["cells"].write_text(csv_text(cell_rows(records)))
    if ratios is not None:
        out["relative"] = path / "relative.csv"
        printed = [
            {**r, "ratio": NO_DATA if r["ratio"] is None else f"{r['ratio']:.4f}"} for r in ratios
        ]
        out["relative"].write_text(csv_text(printed))
    figures = plot_figures(records, path, progress=progress) if plots else []
    result = {k: str(v) for k, v in out.items()}
    result["plots"] = [str(p) for p in figures]
    result["markdown"] = md
    return result
