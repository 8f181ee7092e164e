"""Structured configs: every key, its type, its default and its meaning, in one place.

The dataclasses are registered in Hydra's ConfigStore (:func:`register_configs`); the YAML files
under ``conf/`` only select and override. A typo (``env.densty=0.5``) or a wrong type fails at once
with the key's name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from primal2.env.state import Mode

# ------------------------------------------------------------------------------------- env


@dataclass
class EnvConfig:
    """Common keys of every world."""

    kind: str = MISSING
    """which world: maze, movingai or warehouse (set by the env/ option)"""
    num_agents: int = 8
    """team size"""
    mode: Mode = Mode.lifelong
    """lifelong (new goal on arrival), oneshot (agents vanish on arrival) or classic (agents stay)"""
    max_steps: int = 256
    """episode length limit in joint moves"""
    seed: int = 0
    """fixes the world (when generated), the starts and the whole goal sequence"""
    corridor_placement: bool = True
    """at most one agent starts inside any corridor (the paper's placement rule)"""
    start_goal_distance: float = 2.0
    """minimum Euclidean distance between an agent's start and its first goal"""
    new_goal_distance: int = 3
    """a lifelong goal lies at Chebyshev distance >= this from the goal just reached"""
    distance_cache_mb: int = 256
    """memory bound of the BFS distance-field cache"""


@dataclass
class MazeEnvConfig(EnvConfig):
    """The PRIMAL2 maze generator (a side of ``size`` gives ``(size // 2) * 2 + 3`` cells)."""

    kind: str = "maze"
    size: int = 40
    """requested side; the grid is (size // 2) * 2 + 3 cells wide, as in the original"""
    density: float = 0.3
    """nominal obstacle density in [0, 1); the real fraction is reported beside it"""
    corridor_length: int = 10
    """typical corridor length (the original's wall_components)"""
    go_straight: float = 0.8
    """probability that a growing wall keeps its direction"""


@dataclass
class MovingAIEnvConfig(EnvConfig):
    """A moving.ai benchmark map, with an optional scenario."""

    kind: str = "movingai"
    map: str = MISSING
    """path of the .map file"""
    scen: Optional[str] = None
    """path of a .scen file whose first num_agents rows give starts and first goals"""
    goals_file: Optional[str] = None
    """path of a goals file (JSON, from task=export) holding every agent's lifelong goal sequence"""


@dataclass
class WarehouseEnvConfig(EnvConfig):
    """A generated warehouse; the defaults rebuild moving.ai's warehouse-10-20-10-2-1 exactly."""

    kind: str = "warehouse"
    shelf_width: int = 10
    """cells per shelf along a row"""
    shelf_height: int = 2
    """cells per shelf across rows"""
    shelves_per_row: int = 10
    """shelves side by side"""
    shelf_rows: int = 20
    """rows of shelves"""
    aisle_width: int = 1
    """free cells between neighbouring shelves"""
    margin: int = 25
    """free columns left and right of the shelves"""
    name: str = "warehouse-10-20-10-2-1"
    """the world's name in episode files and reports"""


# ------------------------------------------------------------------------------------- rules


@dataclass
class ConventionsConfig:
    """The corridor conventions of the valid-action masks (see primal2.env.conventions)."""

    no_return: bool = True
    """no move back to the cell occupied one step ago (the action space's rule); inside corridors
    no_reversing replaces it when on, else it holds there too"""
    corridor_blocking: bool = True
    """no entering a corridor at an endpoint whose blocking value is 1"""
    no_reversing: bool = True
    """inside a corridor, no reversing and no waiting unless nothing else is possible"""
    no_following: bool = True
    """no move into a cell another agent holds now (the original's rule; the env itself lets an
    agent follow into a cell vacated in the same step)"""
    reverse_in_deadlock: bool = True
    """with no_reversing: the paper's exception to it, "unless there is a deadlock". Where two
    queues meet head-on inside a corridor, or queues wait to leave onto a decision point whose
    agent may only wait, one queue turns back (primal2.env.conventions.deadlocked); false: the
    original's code, where nobody inside a corridor ever reverses"""


@dataclass
class RewardConfig:
    """Per-step rewards (the paper's Sec. IV-C)."""

    step: float = -0.3
    """every step off goal"""
    idle: Optional[float] = None
    """if set, replaces `step` for a wait off goal (PRIMAL v1 used -0.5)"""
    goal: float = 5.0
    """on arrival at a goal"""
    collision: float = -2.0
    """to a mover that collided and stayed"""


class PredictionAgents(str, Enum):
    """Whose predicted paths the prediction channels count (observation.prediction_agents)."""

    all = "all"
    visible = "visible"


@dataclass
class ObservationConfig:
    """Which observation channels, in which order (see primal2.env.observation)."""

    channels: list[str] = field(
        default_factory=lambda: [
            "agents",
            "own_goal",
            "others_goals",
            "obstacles",
            "path_length",
            "blocking",
            "delta_x",
            "delta_y",
            "predictions",
        ]
    )
    """channel families in order; `predictions` expands to n_pred maps"""
    fov: int = 11
    """side of the square field of view (odd)"""
    n_pred: int = 3
    """number of A* prediction maps (future steps)"""
    prediction_agents: PredictionAgents = PredictionAgents.all
    """whose predicted cells the prediction maps count: all (every other agent whose prediction
    enters the view, as the original code and the shipped models) or visible (only the agents in
    the view, as the paper words it); a checkpoint without this key was trained with all"""
    corridor_radius: int = 2
    """corridor channels are filled only at cells within this many moves"""
    max_goal_distance: float = 60.0
    """the goal vector's magnitude is clipped here"""


# ------------------------------------------------------------------------------------- policy


@dataclass
class PolicyConfig:
    """Widths of the PRIMAL2 actor-critic network (the paper's Sec. IV-D; primal2.policy.net)."""

    name: str = "default"
    """the option's name (policy=default|primal2_paper), kept in checkpoints"""
    conv_channels: int = 32
    """outputs of each of the six 3x3 convolutions of the two VGG blocks (paper: 128)"""
    hidden: int = 256
    """width of the concatenated features, the two FC layers and the LSTM (paper: 512)"""
    goal_fc: int = 12
    """width of the goal-vector FC layer; the last convolution gives hidden - goal_fc features"""


@dataclass
class LossConfig:
    """The A3C, valid and imitation objective and its optimizer (Sec. IV-D, V-A;
    primal2.policy.losses)."""

    value_coef: float = 0.1
    """weight of the L2 value loss (masked where the argmax action is invalid)"""
    policy_coef: float = 0.5
    """weight of the policy-gradient loss -log pi(a|o) A"""
    valid_coef: float = 16.0
    """weight of the valid loss: BCE of sigmoid(logits) against the valid-action mask (Eq. 3)"""
    entropy_coef: float = 0.01
    """weight of the entropy bonus (subtracted from the loss)"""
    gamma: float = 0.95
    """discount factor of returns and advantages"""
    grad_clip: float = 10.0
    """gradients are clipped to this global L2 norm"""
    lr: float = 2e-5
    """NAdam learning rate at episode 0"""
    lr_decay: float = 5e-5
    """learning rate at episode e: lr / sqrt(1 + lr_decay * e)"""


# ------------------------------------------------------------------------------------- learner


class Precision(str, Enum):
    """The arithmetic of the policy network's convolutions (learner.precision and
    planner.precision)."""

    float32 = "float32"
    bfloat16 = "bfloat16"


class RLUpdate(str, Enum):
    """How A3C turns an RL episode into optimizer steps (learner.rl_update)."""

    segment = "segment"
    episode = "episode"


class InvalidLabels(str, Enum):
    """What imitation does with an expert action that the conventions forbid."""

    keep = "keep"
    drop = "drop"
    stay = "stay"


@dataclass
class LearnerConfig:
    """Training (the paper's Sec. V): Ray-distributed A3C with imitation (a3c), or offline
    imitation from a recorded dataset (bc). See primal2.learn."""

    name: str = "a3c"
    """a3c (RL + imitation workers on Ray), bc (behaviour cloning from `dataset`) or dagger
    (the policy acts, the expert= planner labels, on Ray)"""
    max_episodes: int = 35000
    """stop after this many episodes, >= 1 (a3c: RL + IL episodes; bc: optimizer steps)"""
    max_minutes: Optional[float] = None
    """stop after this many minutes of training, > 0, earlier sittings included (None: no limit)"""
    checkpoint_every: int = 100
    """write checkpoints/latest.pt every this many episodes, >= 1 (and on SIGINT/SIGTERM and at
    the end)"""
    resume: bool = False
    """continue from checkpoints/latest.pt in the run dir (rerun with the same hydra.run.dir)"""
    overwrite: bool = False
    """a fresh run (resume=false) in a run dir that holds an earlier run's checkpoints, metrics.jsonl
    or tb/ deletes them and starts afresh; false (default): it stops with an error and touches
    nothing"""
    init: Optional[str] = None
    """start from the weights of this checkpoint (e.g. a bc model before RL fine-tuning), a path or
    a shipped model's name (lifelong, oneshot)"""
    seed: int = 0
    """episode i's world is drawn from (seed, i); the initial weights from seed"""
    num_agents: int = 8
    """agents per training environment (the paper: 8)"""
    team_range: list[int] = field(default_factory=list)
    """[min, max] team size drawn log-uniformly per episode instead of num_agents (empty: off)"""
    warehouse_fraction: float = 0.0
    """fraction of the training episodes played on the warehouse instead of a maze"""
    max_fill: float = 0.2
    """teams are cut to this fraction of the world's free cells"""
    mode: Mode = Mode.lifelong
    """env mode of the training episodes"""
    size_range: list[int] = field(default_factory=lambda: [10, 70])
    """[min, max] requested maze side, drawn uniformly per episode"""
    density_range: list[float] = field(default_factory=lambda: [0.2, 0.7])
    """[min, max] nominal obstacle density, drawn uniformly per episode"""
    corridor_length_range: list[int] = field(default_factory=lambda: [3, 21])
    """[min, max] typical corridor length, drawn uniformly per episode"""
    rl_steps: int = 256
    """length of an RL episode"""
    il_steps: int = 64
    """length of an imitation episode"""
    rl_workers: int = 1
    """Ray workers running RL episodes"""
    critic_warmup: int = 0
    """a3c: RL episodes before this episode index update the value head only (the layers below
    it run without autograd), so that a policy trained by imitation (bc and DAgger train no
    value head) gets a critic before its advantages steer it"""
    rl_update: RLUpdate = RLUpdate.segment
    """a3c: segment (one optimizer step per agent's segment, as the original) or episode (one step
    per RL episode on the team's segments together, each weighted by its length: the gradient of
    the mean over the episode's agent-steps, so a team of 128 moves the weights as far as one of
    8)"""
    il_workers: int = 1
    """Ray workers running imitation episodes (the RL/IL ratio; the paper: 5 RL, 4 IL)"""
    il_source: str = "live"
    """live (the expert= planner, e.g. ODrM* eps=2) or dataset (episodes of `dataset`)"""
    dataset: Any = None
    """recorded dataset folder(s) (datasets/NAME, made by task=record) for il_source=dataset and
    learner=bc: a path, or a list [PATH, PATH]"""
    agents_per_episode: int = 32
    """bc: at most this many agents' sequences are kept per recorded episode (0: all)"""
    max_segment: int = 256
    """an agent's RL experience is cut into segments of at most this many steps"""
    threads: int = 1
    """torch threads per worker"""
    batch_size: int = 32
    """bc: sequences per optimizer step"""
    seq_len: int = 32
    """bc: steps per training sequence (truncated backpropagation through time)"""
    bc_lr: float = 1e-3
    """bc: NAdam learning rate"""
    bc_valid: bool = True
    """bc, dagger: also train the valid head (loss.valid_coef times the valid loss) in every
    behaviour-cloning step"""
    il_valid: bool = False
    """a3c: also put loss.valid_coef times the valid loss on the imitation workers' episodes;
    false (default): cross-entropy alone, as the original, the RL episodes carrying the valid loss
    (the measurement behind it: docs/experiments.md)"""
    precision: Precision = Precision.float32
    """float32, or bfloat16: the network's convolutions under bfloat16 autocast in training
    (1.5-2.2x faster per step on a CPU with AMX; on one without bfloat16 units it runs, slower,
    with one warning; see primal2.policy.precision)"""
    invalid_labels: InvalidLabels = InvalidLabels.keep
    """imitation of expert actions that the conventions forbid (an expert such as PIBT that
    moves into cells being vacated breaks them often): keep them, drop them from the imitation
    loss, or imitate staying instead (the valid loss sees every step either way)"""
    val_fraction: float = 0.05
    """bc: fraction of the dataset's episodes held out to measure accuracy"""
    cache_mb: int = 4096
    """bc, dagger: memory for the rendered demonstrations (float16 maps); a dataset that needs
    more stops with an error naming this key"""
    dagger_buffer: int = 2048
    """dagger: labelled agent sequences kept (the oldest go first)"""
    dagger_beta: float = 0.0
    """dagger: probability that an agent takes the expert's action instead of the policy's"""
    dagger_decay: float = 0.999
    """dagger: dagger_beta is multiplied by this per collected episode"""
    dagger_steps: int = 8
    """dagger: behaviour-cloning steps per collected episode (on Ray, taken while the collectors
    play)"""
    dagger_workers: int = 1
    """dagger: Ray workers collecting episodes while the learner trains"""
    dataset_fraction: Optional[float] = None
    """dagger: fraction of the behaviour-cloning steps drawn from the recorded `dataset` rather
    than the collected buffer (None: in proportion to their active agent steps)"""
    log_every: int = 10
    """episodes between metric records"""
    tensorboard: bool = True
    """also write TensorBoard events into the run dir"""
    loss: LossConfig = field(default_factory=LossConfig)
    """loss weights, discount and optimizer"""


# ------------------------------------------------------------------------------------- planners


@dataclass
class PlannerConfig:
    """Keys every planner has."""

    name: str = MISSING
    """registry name of the planner"""
    time_limit: float = 60.0
    """seconds per planning call; a call over it ends a lifelong episode as timed out"""


@dataclass
class RandomPlannerConfig(PlannerConfig):
    name: str = "random"
    valid_only: bool = True
    """sample uniformly among the valid actions (else among all five)"""
    seed: int = 0
    """seed of the action sampler"""


@dataclass
class GreedyPlannerConfig(PlannerConfig):
    name: str = "greedy"


@dataclass
class PIBTConfig(PlannerConfig):
    """PIBT, priority inheritance with backtracking (primal2.planners.pibt)."""

    name: str = "pibt"
    seed: int = 0
    """seed of the priority tie-breakers and of the tie-breaks among equally good cells"""
    conventions: bool = False
    """choose only among env.valid_actions() (the conventions= rules), for demonstrations that a
    convention-abiding policy can imitate"""


@dataclass
class CBSHConfig(PlannerConfig):
    """CBSH-RCT, optimal conflict-based search with symmetry reasoning (primal2.planners.cbsh)."""

    name: str = "cbsh"
    prioritize_conflicts: bool = True
    """split cardinal conflicts first, then semi-cardinal, then non-cardinal (MDD classification)"""
    bypass: bool = True
    """adopt a child's paths into its parent when they cost the same and conflict less"""
    heuristic: str = "wdg"
    """admissible high-level heuristic: none, cg (conflict graph), dg (dependency graph) or wdg"""
    rectangle: bool = True
    """rectangle reasoning (barrier constraints for agents crossing an open area)"""
    corridor: bool = True
    """corridor reasoning (range constraints for agents meeting head on in a corridor)"""
    target: bool = True
    """target reasoning (length constraints for agents crossing a finished agent's goal)"""
    wdg_node_limit: int = 10
    """expansions of each two-agent search behind a WDG edge weight"""


@dataclass
class PBSConfig(PlannerConfig):
    """Windowed priority-based search, RHCR (primal2.planners.pbs)."""

    name: str = "pbs"
    window: int = 5
    """w: conflicts are resolved within this many steps; beyond it agents follow shortest paths"""
    horizon: int = 5
    """h: replan every this many steps (and at every goal arrival)"""


@dataclass
class ODrMStarConfig(PlannerConfig):
    """ODrM*, recursive M* with operator decomposition (primal2.planners.odrmstar)."""

    name: str = "odrmstar"
    inflation: float = 2.0
    """ε >= 1: the open list is ordered by g + ε·h, and plans cost at most ε x the optimum (1: optimal)"""
    recursive: bool = True
    """rM*: collision sets merge only when they overlap, each set solved by its own sub-planner (false: plain M*)"""
    operator_decomposition: bool = True
    """one agent moves at a time inside a joint step (false: all moves of the colliding agents at once)"""
    col_set_memory: bool = True
    """agents coupled at a node stay coupled along their sub-planner's cached path (used at ε > 1)"""
    max_nodes: int = 8388608
    """search nodes per call (about 250 bytes each) before the call gives up as timed out"""


@dataclass
class PolicyPlannerConfig(PlannerConfig):
    """A learned policy as a decentralized planner (planner=primal2|primal;
    primal2.planners.learned)."""

    name: str = "primal2"
    checkpoint: Optional[str] = None
    """the .pt checkpoint to run: a path, or a shipped model's name (``lifelong``, ``oneshot``;
    see primal2.models); planner=primal2 defaults to lifelong. Its observation config must
    match observation="""
    greedy: bool = False
    """take each agent's most probable action; false (default, as the original): sample from the
    policy renormalised over the valid actions, seeded by planner.seed and env.seed"""
    mask_invalid: bool = True
    """choose among env.valid_actions() only (the policy renormalised over the valid actions)"""
    temperature: float = 1.0
    """sample from softmax(logits / temperature) (> 0; with greedy=false): 1 is the policy as
    trained, lower is closer to greedy, higher closer to uniform"""
    threads: int = 2
    """torch.set_num_threads for the forward passes"""
    precision: Precision = Precision.float32
    """float32, or bfloat16: the convolutions in bfloat16 (2.5-4.5x faster on a CPU with
    AVX512-BF16 or AMX; without them it runs, slower, with one warning; logits within about 1 %
    of float32's; see primal2.policy.precision)"""
    shield: Optional[str] = None
    """pibt: the policy's preferences rank PIBT's candidates, which resolves collisions and
    deadlocks (beyond the paper); null: the policy alone"""
    seed: int = 0
    """seed of the action sampler (with greedy=false)"""


# ------------------------------------------------------------------------------------- evaluation


@dataclass
class SuiteConfig:
    """A test suite: the scenario cells every planner faces (see primal2.eval.suites).

    Each list is one axis of the grid of cells. An empty list (a None value) takes the matching
    env.* key; an env.* key given on the command line replaces the suite's list with its value, so
    that ``-m env.density=0.3,0.65`` sweeps a suite one density per job.
    """

    name: str = MISSING
    """the suite's name in results and reports"""
    world: str = "maze"
    """maze (the generated worlds of the paper's Sec. VI) or movingai (maps under maps_dir)"""
    mode: Optional[Mode] = None
    """lifelong or oneshot (None: env.mode)"""
    num_agents: list[int] = field(default_factory=list)
    """team sizes (empty: [env.num_agents])"""
    sizes: list[int] = field(default_factory=list)
    """maze: requested world sides (empty: [env.size])"""
    densities: list[float] = field(default_factory=list)
    """maze: nominal obstacle densities (empty: [env.density])"""
    corridor_lengths: list[int] = field(default_factory=list)
    """maze: typical corridor lengths (empty: [env.corridor_length])"""
    max_agents: dict[int, int] = field(default_factory=dict)
    """maze: the largest team per world side; larger teams are left out (the paper's exclusions)"""
    maps: list[str] = field(default_factory=list)
    """movingai: map names under maps_dir, or .map paths (empty: [env.map])"""
    maps_dir: str = "/work/shared/movingai"
    """movingai: the folder of the benchmark .map and .scen files"""
    starts: str = "random"
    """movingai: random (seeded placement) or scen (scenario i reads MAP-random-{i+1}.scen)"""
    max_fill: float = 0.7
    """movingai: teams larger than this fraction of a map's free cells are left out"""
    scenarios_per_cell: int = 50
    """scenarios per cell; scenario i of every cell has the seed `seed + i`"""
    seed: Optional[int] = None
    """base seed of the scenarios (None: env.seed)"""
    max_steps: Optional[int] = None
    """episode length (None: the paper's, by mode and world side; env.max_steps on the command line wins)"""
    success_fraction: float = 0.95
    """one-shot: the fraction of the team that must arrive for the 95 % success metric"""
    subsets: int = 10
    """one-shot, centralized planners: random team subsets of that fraction tried for the 95 % metric"""
    scenarios: Optional[str] = None
    """a scenarios .jsonl file to run instead of the suite's cells"""
    materialize: bool = False
    """scenarios.jsonl also holds every world, its starts and goal sequences (for other planners)"""
    save_episodes: int = 1
    """the first k scenarios of every cell are saved as MCAP episodes (0: none)"""


# ------------------------------------------------------------------------------------- tasks


@dataclass
class TaskConfig:
    name: str = MISSING
    """which task runs: rollout, ..."""


@dataclass
class TrainTaskConfig(TaskConfig):
    name: str = "train"
    progress: bool = True
    """show a progress bar on stderr"""
    plot: bool = True
    """draw training_curves.png into the run dir at the end"""


@dataclass
class RolloutTaskConfig(TaskConfig):
    name: str = "rollout"
    quiet: bool = False
    """print only the summary JSON line"""


@dataclass
class ExportTaskConfig(TaskConfig):
    """Writes the env's world and scenario as moving.ai files (see primal2.world.exchange)."""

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
class EvaluateTaskConfig(TaskConfig):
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
    name: str = "report"
    bins: list[str] = field(default_factory=lambda: ["4-64", "128-512", "1024-2048"])
    """team-size bins of the Table I layout, as "lo-hi" (inclusive)"""
    plots: bool = True
    """draw the PNG figures beside the tables"""


@dataclass
class RecordTaskConfig(TaskConfig):
    name: str = "record"
    progress: bool = True
    """show a progress bar (episodes/s) on stderr"""


@dataclass
class ReplayTaskConfig(TaskConfig):
    name: str = "replay"


@dataclass
class DatasetConfig:
    """An expert-demonstration dataset (``task=record``), drawn with the paper's training
    randomization (Sec. V-A-3): every episode gets its own maze."""

    name: Optional[str] = None
    """the dataset's folder under `root` (required by task=record)"""
    root: str = "datasets"
    """where datasets live, relative to the working directory"""
    episodes: int = 100
    """number of episodes; raising it on an existing dataset records only the new ones"""
    seed: int = 0
    """episode i's world, starts and goals come from a seed derived from (seed, i)"""
    size_range: list[int] = field(default_factory=lambda: [10, 70])
    """[min, max] requested maze side, drawn uniformly (integers, inclusive)"""
    density_range: list[float] = field(default_factory=lambda: [0.2, 0.7])
    """[min, max] nominal obstacle density, drawn uniformly"""
    corridor_length_range: list[int] = field(default_factory=lambda: [3, 21])
    """[min, max] typical corridor length, drawn uniformly (integers, inclusive)"""
    num_agents: int = 8
    """team size of every episode"""
    mode: Mode = Mode.lifelong
    """env mode of every episode"""
    max_steps: int = 64
    """episode length (the paper's imitation episodes have 64 steps)"""
    go_straight: float = 0.8
    """maze generator: probability that a growing wall keeps its direction"""
    corridor_placement: bool = True
    """at most one agent starts inside any corridor"""
    start_goal_distance: float = 2.0
    """minimum Euclidean distance between an agent's start and its first goal"""
    new_goal_distance: int = 3
    """a lifelong goal lies at Chebyshev distance >= this from the goal just reached"""


@dataclass
class RayConfig:
    """Where parallel work runs: a local Ray cluster, or an existing one at `address`."""

    enabled: bool = True
    """run on Ray workers (false: one at a time in this process)"""
    address: Optional[str] = None
    """join this cluster (e.g. ray://host:10001 or auto) instead of starting a local one"""
    num_cpus: int = 2
    """CPUs (parallel workers) of the local cluster"""
    object_store_memory: int = 1_000_000_000
    """bytes of the local cluster's object store"""


@dataclass
class VizConfig:
    """What a rerun recording (``.rrd``) shows besides the world, agents and goals."""

    trail: int = 8
    """steps of past positions drawn behind each agent (0: none)"""
    goal_lines: bool = False
    """draw a line from each agent to its goal"""
    corridors: bool = True
    """overlay corridor cells, endpoints and decision points"""


@dataclass
class ReplayConfig:
    """``task=replay path=FILE``: convert an episode to ``.rrd`` and show it."""

    spawn: bool = True
    """open the rerun viewer when a display is available (false: only write the .rrd)"""
    output: Optional[str] = None
    """where the .rrd goes (default: FILE.rrd beside FILE.mcap, replacing only a primal2 .rrd)"""
    overwrite: bool = False
    """replace an existing .rrd at the output (never the episode being replayed)"""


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
class Config:
    """The root of every composed config."""

    env: Any = MISSING
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    conventions: ConventionsConfig = field(default_factory=ConventionsConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """the network's widths (a policy/ option)"""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """training (task=train; the +experiment= files)"""
    planner: Any = MISSING
    expert: Any = None
    """the planner that records demonstrations (task=record); any planner schema"""
    task: Any = MISSING
    suite: Any = MISSING
    """the test suite of task=evaluate (a suite/ option)"""
    record: RecordConfig = field(default_factory=RecordConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    viz: VizConfig = field(default_factory=VizConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    path: Optional[str] = None
    """the file or folder a task reads (task=replay path=FILE.mcap|FILE.rrd, task=report path=DIR)"""


def _store_planner(cs: ConfigStore, name: str, node: type) -> None:
    """A planner schema serves both ``planner=NAME`` and ``expert=NAME`` (demonstrations)."""
    cs.store(group="planner", name=f"base_{name}", node=node)
    cs.store(group="expert", name=f"base_{name}", node=node)


def register_configs() -> None:
    """Register every schema in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="env", name="base_maze", node=MazeEnvConfig)
    cs.store(group="env", name="base_movingai", node=MovingAIEnvConfig)
    cs.store(group="env", name="base_warehouse", node=WarehouseEnvConfig)
    cs.store(group="observation", name="base_observation", node=ObservationConfig)
    _store_planner(cs, "random", RandomPlannerConfig)
    _store_planner(cs, "greedy", GreedyPlannerConfig)
    _store_planner(cs, "pibt", PIBTConfig)
    _store_planner(cs, "cbsh", CBSHConfig)
    _store_planner(cs, "pbs", PBSConfig)
    _store_planner(cs, "odrmstar", ODrMStarConfig)
    _store_planner(cs, "primal2", PolicyPlannerConfig)
    cs.store(group="policy", name="base_policy", node=PolicyConfig)
    cs.store(group="task", name="base_rollout", node=RolloutTaskConfig)
    cs.store(group="task", name="base_train", node=TrainTaskConfig)
    cs.store(group="learner", name="base_learner", node=LearnerConfig)
    cs.store(group="task", name="base_export", node=ExportTaskConfig)
    cs.store(group="task", name="base_average", node=AverageTaskConfig)
    cs.store(group="task", name="base_evaluate", node=EvaluateTaskConfig)
    cs.store(group="task", name="base_report", node=ReportTaskConfig)
    cs.store(group="suite", name="base_suite", node=SuiteConfig)
    cs.store(group="task", name="base_record", node=RecordTaskConfig)
    cs.store(group="task", name="base_replay", node=ReplayTaskConfig)


register_configs()
