"""The tasks' schemas: ``task=NAME`` selects one (``task.*``), and the outputs of rollouts
(``record``) and replays (``replay``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from omegaconf import MISSING

from primal2.eval.report import TABLE1_BINS


@dataclass
class TaskConfig:
    """Keys every task has."""

    name: str = MISSING
    """which task runs: rollout, record, replay, evaluate, report, export, train or average"""


@dataclass
class RolloutTaskConfig(TaskConfig):
    """One episode of one planner (primal2.tasks.rollout)."""

    name: str = "rollout"
    quiet: bool = False
    """print only the summary JSON line"""
    progress: bool = True
    """show the steps, goals and goals per step on stderr (a bar on a terminal, a plain line
    every 10 s in a log)"""


@dataclass
class TrainTaskConfig(TaskConfig):
    """Training under learner= (primal2.tasks.train)."""

    name: str = "train"
    progress: bool = True
    """show a progress bar on stderr"""
    plot: bool = True
    """draw training_curves.png into the run dir at the end"""


@dataclass
class RecordTaskConfig(TaskConfig):
    """Expert demonstrations into dataset.root/dataset.name (primal2.tasks.record)."""

    name: str = "record"
    progress: bool = True
    """show a progress bar (episodes/s) on stderr"""


@dataclass
class ReplayTaskConfig(TaskConfig):
    """An episode in the rerun viewer (primal2.tasks.replay; its keys are replay.*)."""

    name: str = "replay"


@dataclass
class EvaluateTaskConfig(TaskConfig):
    """One planner on a test suite (primal2.tasks.evaluate)."""

    name: str = "evaluate"
    label: Optional[str] = None
    """the planner's name in results and reports (default: planner.name)"""
    progress: bool = True
    """show a progress bar on stderr"""
    report: bool = True
    """write the report tables and plots into the run dir at the end"""
    scenarios_only: bool = False
    """write scenarios.jsonl into the run dir and stop"""


@dataclass
class ReportTaskConfig(TaskConfig):
    """Tables and plots of every results.jsonl under path= (primal2.tasks.report)."""

    name: str = "report"
    bins: list[str] = field(default_factory=lambda: list(TABLE1_BINS))
    """team-size bins of the Table I layout, as "lo-hi" (inclusive)"""
    plots: bool = True
    """draw the PNG figures beside the tables"""
    progress: bool = True
    """show the results files read and the figures drawn on stderr"""
    planners: list[str] = field(default_factory=list)
    """report only these planners' results (their labels, task.label of task=evaluate, else the
    planner's name); empty: every planner under path="""
    out_dir: Optional[str] = None
    """write the report's files here (created if missing) instead of into path="""
    baseline: Optional[str] = None
    """a planner's label (e.g. pibt): also report every lifelong cell's throughput relative to
    its in the same suite, world and team size (relative.csv, and a table per suite)"""


@dataclass
class ExportTaskConfig(TaskConfig):
    """Writes the env's world and scenario as moving.ai files (see primal2.env.exchange)."""

    name: str = "export"
    dir: Optional[str] = None
    """the folder of the .map, .scen and .goals.json files (default: the Hydra run dir)"""
    goals: Optional[int] = None
    """goals per agent in the goals file (default: as many as env.max_steps may need)"""
    stem: Optional[str] = None
    """file names STEM.map, STEM.scen, STEM.goals.json (default: the world's name)"""


@dataclass
class AverageTaskConfig(TaskConfig):
    """Averages the weights of checkpoints of one shape into a new one (primal2.policy.averaging)."""

    name: str = "average"
    checkpoints: list[str] = field(default_factory=list)
    """the checkpoints to average: paths, or shipped models' names (lifelong, oneshot)"""
    weights: list[float] = field(default_factory=list)
    """one weight per checkpoint, normalised to sum 1 (empty: equal weights)"""
    out: Optional[str] = None
    """the new checkpoint, which must not exist yet (default: averaged.pt in the Hydra run dir)"""


@dataclass
class RecordConfig:
    """What a rollout writes beside its summary."""

    mcap: bool = True
    """write episode.mcap"""
    rerun: bool = True
    """write episode.rrd beside episode.mcap"""
    out_dir: Optional[str] = None
    """where episode files go (default: the Hydra run dir)"""
    overwrite: bool = False
    """replace an episode.mcap / episode.rrd already in the folder (false: the rollout refuses
    to start, naming the file)"""


@dataclass
class ReplayConfig:
    """``task=replay path=FILE``: convert an episode to ``.rrd`` and show it."""

    spawn: bool = True
    """open the rerun viewer when a display is available (false: only write the .rrd)"""
    output: Optional[str] = None
    """where the .rrd goes (default: FILE.rrd beside FILE.mcap, replacing only a primal2 .rrd)"""
    overwrite: bool = False
    """replace an existing .rrd at the output (never the episode being replayed)"""
