"""Episodes as rerun recordings (``.rrd``), for the rerun viewer (rerun-sdk 0.41).

One recording per episode, on the ``step`` timeline (t = 0..T, the state after step t):

=================================  ==============================================================
entity                             content
=================================  ==============================================================
``/world/grid``                    the obstacles as a segmentation image (static); corridor cells
                                   as their own class when ``viz.corridors``
``/world/corridors/endpoints``     corridor endpoints and ``.../decision_points`` (static, with
                                   ``viz.corridors``)
``/world/agents``                  one point per active agent, coloured and labelled by id
``/world/goals``                   one box per active agent's goal, in the agent's colour
``/world/trails``                  the last ``viz.trail`` steps of each agent's path (optional)
``/world/goal_lines``              a line from each agent to its goal (``viz.goal_lines``)
``/metrics/throughput``            goals reached so far / steps so far
``/metrics/goals_reached``         goals reached at each step
``/metrics/planning_seconds``      the planner's time for each step, where known
``/metrics/active_agents``         agents still in the world (one-shot episodes)
``/episode``                       the episode's metadata as a text document (static)
=================================  ==============================================================

Colours and labels come from an annotation context on ``/world``: class 0 free, 1 obstacle,
2 corridor, and class ``AGENT_CLASS + i`` for agent ``i``, so agents and goals need only class ids
per step. Image space has x = column and y = row; a cell's centre is ``(col + 0.5, row + 0.5)``.
A default blueprint puts the world beside the metric plots.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from primal2.data.episode_file import Episode
from primal2.viz.config import VizConfig
from primal2.world.corridors import corridors

#: Class id of agent 0 in the annotation context (lower ids are the grid's classes).
AGENT_CLASS = 16
FREE, OBSTACLE, CORRIDOR = 0, 1, 2
_GRID_CLASSES = [
    rr.ClassDescription(info=rr.AnnotationInfo(id=FREE, label="free", color=(245, 245, 245))),
    rr.ClassDescription(info=rr.AnnotationInfo(id=OBSTACLE, label="obstacle", color=(55, 55, 60))),
    rr.ClassDescription(
        info=rr.AnnotationInfo(id=CORRIDOR, label="corridor", color=(205, 220, 240))
    ),
]


def agent_colors(n: int) -> np.ndarray:
    """``(n, 3)`` uint8 distinct colours: hues spaced by the golden ratio, full saturation."""
    h = (np.arange(n) * 0.618033988749895) % 1.0
    s, v = 0.75, 0.9
    i = np.floor(h * 6).astype(np.int64) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    vv = np.full(n, v)
    pp, qq, tt = np.full(n, p), q, t
    table = np.stack(
        [
            np.stack([vv, tt, pp], 1),
            np.stack([qq, vv, pp], 1),
            np.stack([pp, vv, tt], 1),
            np.stack([pp, qq, vv], 1),
            np.stack([tt, pp, vv], 1),
            np.stack([vv, pp, qq], 1),
        ]
    )  # (6, n, 3)
    rgb = table[i, np.arange(n)]
    return np.round(rgb * 255).astype(np.uint8)


def cell_centers(rc: np.ndarray) -> np.ndarray:
    """``(..., 2)`` (row, col) cells -> ``(..., 2)`` float32 image points (x, y)."""
    rc = np.asarray(rc)
    return np.stack([rc[..., 1] + 0.5, rc[..., 0] + 0.5], axis=-1).astype(np.float32)


def episode_blueprint(name: str, one_shot: bool, has_timing: bool) -> rrb.Blueprint:
    """The default layout: the world on the left, the metrics and metadata on the right."""
    plots: list[rrb.View] = [
        rrb.TimeSeriesView(origin="/metrics/throughput", name="throughput"),
        rrb.TimeSeriesView(origin="/metrics/goals_reached", name="goals reached per step"),
    ]
    if has_timing:
        plots.append(rrb.TimeSeriesView(origin="/metrics/planning_seconds", name="planning (s)"))
    if one_shot:
        plots.append(rrb.TimeSeriesView(origin="/metrics/active_agents", name="active agents"))
    plots.append(rrb.TextDocumentView(origin="/episode", name="episode"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name=name),
            rrb.Vertical(*plots),
            column_shares=[3, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def _metadata_text(meta: dict) -> str:
    rows = [
        f"| {k} | {v} |"
        for k, v in meta.items()
        if k not in ("step_seconds", "planner_config") and not isinstance(v, (list, dict))
    ]
    return "| key | value |\n|---|---|\n" + "\n".join(rows)


def log_episode(
    episode: Episode,
    path: str | Path,
    viz: VizConfig | None = None,
    step_seconds: list[float] | np.ndarray | None = None,
) -> Path:
    """Write an episode as a rerun recording.

    Args:
        episode: the episode (as read by :func:`primal2.data.episode_file.read_episode`).
        path: the ``.rrd`` file to write (atomically: a temporary file beside it, renamed).
        viz: what the recording shows besides the world, agents and goals (default: the
            schema's defaults).
        step_seconds: ``(T,)`` planning time of each step; default: the file's
            ``step_seconds`` metadata, if any.

    Returns:
        The path written.
    """
    viz = viz or VizConfig()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    grid = episode.grid
    pos, goals, active, reached = episode.positions, episode.goals, episode.active, episode.reached
    t1 = active.shape[0]
    if step_seconds is None:
        step_seconds = episode.meta.get("step_seconds")
    timing = None
    if step_seconds is not None and len(step_seconds):
        timing = np.asarray(step_seconds, dtype=np.float64)[: t1 - 1]
    one_shot = episode.meta.get("mode") == "oneshot"

    rec = rr.RecordingStream("primal2", recording_id=str(uuid.uuid4()))
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    name = str(episode.meta.get("map", grid.name))
    # A fresh hidden name beside the target (never a user's file), removed if anything fails, so
    # the target is either untouched or the whole recording.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        rec.save(tmp, default_blueprint=episode_blueprint(name, one_shot, timing is not None))
        try:
            _log_static(rec, episode, viz)
            _log_agents(rec, pos, goals, active, viz)
            _log_metrics(rec, reached, active, timing, one_shot)
            rec.flush()
        finally:
            rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _log_static(rec: rr.RecordingStream, episode: Episode, viz: VizConfig) -> None:
    grid = episode.grid
    n = episode.num_agents
    colors = agent_colors(n)
    agents = [
        rr.ClassDescription(
            info=rr.AnnotationInfo(id=AGENT_CLASS + i, label=str(i), color=tuple(colors[i]))
        )
        for i in range(n)
    ]
    rec.log("world", rr.AnnotationContext(_GRID_CLASSES + agents), static=True)
    classes = grid.obstacles.astype(np.uint8) * OBSTACLE
    cor = corridors(grid)
    if viz.corridors:
        classes[cor.corridor_id >= 0] = CORRIDOR
    rec.log("world/grid", rr.SegmentationImage(classes, draw_order=0.0), static=True)
    if viz.corridors and cor.num_corridors:
        rec.log(
            "world/corridors/endpoints",
            rr.Points2D(
                cell_centers(np.argwhere(cor.is_endpoint)),
                radii=0.15,
                colors=(60, 110, 200),
                draw_order=1.0,
            ),
            static=True,
        )
        rec.log(
            "world/corridors/decision_points",
            rr.Points2D(
                cell_centers(np.argwhere(cor.is_decision_point)),
                radii=0.15,
                colors=(230, 150, 30),
                draw_order=1.0,
            ),
            static=True,
        )
    rec.log("world/agents", rr.Points2D.from_fields(radii=0.38, draw_order=4.0), static=True)
    rec.log(
        "world/goals",
        rr.Boxes2D.from_fields(radii=0.07, show_labels=False, draw_order=2.0),
        static=True,
    )
    rec.log(
        "episode",
        rr.TextDocument(_metadata_text(episode.meta), media_type="text/markdown"),
        static=True,
    )


def _log_agents(
    rec: rr.RecordingStream,
    pos: np.ndarray,
    goals: np.ndarray,
    active: np.ndarray,
    viz: VizConfig,
) -> None:
    t1, n = active.shape
    steps = rr.TimeColumn("step", sequence=np.arange(t1))
    lengths = active.sum(axis=1)
    ids = np.broadcast_to(np.arange(n), (t1, n))[active] + AGENT_CLASS
    rec.send_columns(
        "world/agents",
        indexes=[steps],
        columns=rr.Points2D.columns(positions=cell_centers(pos[active]), class_ids=ids).partition(
            lengths
        ),
    )
    # half_sizes is the boxes' required component: one per box, or only one box is drawn.
    rec.send_columns(
        "world/goals",
        indexes=[steps],
        columns=rr.Boxes2D.columns(
            half_sizes=np.full((ids.size, 2), 0.42, dtype=np.float32),
            centers=cell_centers(goals[active]),
            class_ids=ids,
        ).partition(lengths),
    )
    if viz.trail <= 0 and not viz.goal_lines:
        return
    xy = cell_centers(pos)  # (T + 1, N, 2)
    gxy = cell_centers(goals)
    for t in range(t1):
        rec.set_time("step", sequence=t)
        live = np.flatnonzero(active[t])
        if viz.trail > 0:
            window = xy[max(0, t - viz.trail) : t + 1, live].transpose(1, 0, 2)  # (n, k, 2)
            rec.log(
                "world/trails",
                rr.LineStrips2D(
                    window,
                    radii=0.08,
                    class_ids=live + AGENT_CLASS,
                    show_labels=False,
                    draw_order=3.0,
                ),
            )
        if viz.goal_lines:
            lines = np.stack([xy[t, live], gxy[t, live]], axis=1)  # (n, 2, 2)
            rec.log(
                "world/goal_lines",
                rr.LineStrips2D(
                    lines,
                    radii=0.04,
                    class_ids=live + AGENT_CLASS,
                    show_labels=False,
                    draw_order=2.5,
                ),
            )
    rec.reset_time()


def _log_metrics(
    rec: rr.RecordingStream,
    reached: np.ndarray,
    active: np.ndarray,
    timing: np.ndarray | None,
    one_shot: bool,
) -> None:
    t1 = reached.shape[0]
    per_step = reached.sum(axis=1).astype(np.float64)
    done = np.cumsum(per_step)
    steps = np.arange(1, t1)

    def series(entity: str, name: str, color: tuple, at: np.ndarray, values: np.ndarray) -> None:
        rec.log(entity, rr.SeriesLines(names=name, colors=[color], widths=1.5), static=True)
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn("step", sequence=at)],
            columns=rr.Scalars.columns(scalars=values),
        )

    if t1 > 1:
        series("metrics/throughput", "throughput", (40, 120, 200), steps, done[1:] / steps)
        series("metrics/goals_reached", "goals reached", (60, 160, 80), steps, per_step[1:])
    if timing is not None and timing.size:
        series(
            "metrics/planning_seconds",
            "planning (s)",
            (200, 90, 40),
            np.arange(1, timing.size + 1),
            timing,
        )
    if one_shot:
        series(
            "metrics/active_agents",
            "active agents",
            (120, 80, 170),
            np.arange(t1),
            active.sum(axis=1).astype(np.float64),
        )
