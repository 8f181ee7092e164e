"""The learners' schemas: the keys every learner has, then ``learner=a3c``, ``learner=bc`` and
``learner=dagger`` each with only its own keys, so that a key of one learner is an error under
another (``learner=bc learner.rl_workers=4`` fails at once, naming the key)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Optional

from omegaconf import MISSING

from primal2.env.config import TrainingWorldsConfig
from primal2.errors import ConfigError
from primal2.policy.config import InvalidLabels, LossConfig, Precision, check_device


class RLUpdate(str, Enum):
    """How A3C turns an RL episode into optimizer steps (learner.rl_update)."""

    segment = "segment"
    episode = "episode"


class A3CUpdate(str, Enum):
    """What A3C's workers send the learner (learner.update)."""

    auto = "auto"
    experience = "experience"
    gradients = "gradients"


class ILSource(str, Enum):
    """Where A3C's imitation episodes come from (learner.il_source)."""

    live = "live"
    dataset = "dataset"


def _at_least(key: str, value: float, low: float) -> None:
    if value < low:
        raise ConfigError(f"learner.{key}={value}: expected an integer >= {low}")


def _fraction(key: str, value: float, closed_low: bool = True) -> None:
    if not (0.0 <= value <= 1.0) or (value == 0.0 and not closed_low):
        raise ConfigError(
            f"learner.{key}={value}: expected a value in {'[' if closed_low else '('}0.0, 1.0]"
        )


@dataclass
class LearnerConfig:
    """The keys of every learner (the paper's Sec. V; primal2.learn)."""

    name: str = MISSING
    """a3c (RL + imitation workers on Ray), bc (behaviour cloning from `dataset`) or dagger
    (the policy acts, the expert= planner labels, on Ray); set by the learner= option"""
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
    threads: int = 1
    """torch threads per worker (and of the learner)"""
    device: str = "auto"
    """where the learner's forward/backward passes and optimizer run: auto (the first CUDA
    device where torch sees one, else the CPU), cpu, cuda or cuda:N; rollout workers stay on
    the CPU"""
    precision: Precision = Precision.float32
    """float32, or bfloat16: the network's convolutions under bfloat16 autocast in training
    (1.5-2.2x faster per step on a CPU with AMX; on one without bfloat16 units it runs, slower,
    with one warning; see primal2.policy.precision)"""
    invalid_labels: InvalidLabels = InvalidLabels.keep
    """imitation of expert actions that the conventions forbid (an expert such as PIBT that
    moves into cells being vacated breaks them often): keep them, drop them from the imitation
    loss, or imitate staying instead (the valid loss sees every step either way)"""
    log_every: int = 10
    """episodes between metric records"""
    tensorboard: bool = True
    """also write TensorBoard events into the run dir"""
    loss: LossConfig = field(default_factory=LossConfig)
    """loss weights, discount and optimizer"""

    def __post_init__(self) -> None:
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ConfigError(
                f"learner.max_minutes={self.max_minutes}: expected a number of minutes > 0 "
                "(or null for no time limit)"
            )
        for key in ("max_episodes", "checkpoint_every", "log_every", "threads"):
            _at_least(key, getattr(self, key), 1)
        check_device("learner.device", self.device)
        if self.resume and self.overwrite:
            raise ConfigError(
                "learner.resume=true and learner.overwrite=true: choose one (continue the run in "
                "the run dir, or delete its outputs and start afresh)"
            )


@dataclass
class A3CConfig(LearnerConfig):
    """Ray-distributed A3C with the valid loss and imitation (the paper's Sec. V-B;
    primal2.learn.a3c)."""

    name: str = "a3c"
    worlds: TrainingWorldsConfig = field(default_factory=TrainingWorldsConfig)
    """the randomized training worlds and teams"""
    rl_steps: int = 256
    """length of an RL episode"""
    il_steps: int = 64
    """length of an imitation episode"""
    rl_workers: int = 1
    """Ray workers running RL episodes"""
    il_workers: int = 1
    """Ray workers running imitation episodes (the RL/IL ratio; the paper: 5 RL, 4 IL)"""
    critic_warmup: int = 0
    """RL episodes before this episode index update the value head only (the layers below it run
    without autograd), so that a policy trained by imitation (bc and DAgger train no value head)
    gets a critic before its advantages steer it"""
    update: A3CUpdate = A3CUpdate.auto
    """experience: workers play with inference-only networks and send their episodes (float16
    observations), the learner computes every loss on its device (learner.device); gradients:
    workers compute the gradients and the learner applies them (the paper's A3C). Both give the
    same update for the same episodes. auto: experience with a CUDA learner, gradients with a CPU
    one, where the learner's loss computation would be one process's serial work (the
    measurement behind it: docs/scaling.md)"""
    worlds_per_worker: int = 1
    """RL worlds each RL worker plays at once, one batched forward pass for all their agents
    (each world is its own episode of the budget)"""
    batch_episodes: int = 1
    """learner.update=experience with rl_update=episode: RL episodes per optimizer step (their
    agent-steps weighted alike; 1: one step per episode, as rl_update=episode)"""
    rl_update: RLUpdate = RLUpdate.segment
    """segment (one optimizer step per agent's segment, as the original) or episode (one step per
    RL episode on the team's segments together, each weighted by its length: the gradient of the
    mean over the episode's agent-steps, so a team of 128 moves the weights as far as one of 8)"""
    max_segment: int = 256
    """an agent's RL experience is cut into segments of at most this many steps"""
    il_source: ILSource = ILSource.live
    """live (the expert= planner, e.g. ODrM* eps=2) or dataset (episodes of `dataset`)"""
    dataset: list[str] = field(default_factory=list)
    """recorded dataset folders ([datasets/NAME, ...], made by task=record) for il_source=dataset"""
    il_valid: bool = False
    """also put loss.valid_coef times the valid loss on the imitation workers' episodes; false
    (default): cross-entropy alone, as the original, the RL episodes carrying the valid loss (the
    measurement behind it: docs/experiments.md)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.worlds.check("learner.worlds")
        for key in ("rl_steps", "il_steps", "max_segment", "worlds_per_worker", "batch_episodes"):
            _at_least(key, getattr(self, key), 1)
        for key in ("rl_workers", "il_workers", "critic_warmup"):
            _at_least(key, getattr(self, key), 0)
        if self.update == A3CUpdate.gradients and self.batch_episodes > 1:
            raise ConfigError(
                f"learner.batch_episodes={self.batch_episodes} needs learner.update=experience "
                "(or auto): with gradients each worker's episode is its own step"
            )
        if self.rl_workers + self.il_workers < 1:
            raise ConfigError(
                f"learner.rl_workers={self.rl_workers} + learner.il_workers="
                f"{self.il_workers}: a3c needs at least one worker"
            )
        if self.il_source == ILSource.dataset and self.il_workers and not self.dataset:
            raise ConfigError("learner.il_source=dataset needs learner.dataset=[datasets/NAME]")


@dataclass
class BCConfig(LearnerConfig):
    """Offline behaviour cloning from recorded demonstrations (primal2.learn.bc)."""

    name: str = "bc"
    checkpoint_every: int = 500
    """write checkpoints/latest.pt every this many optimizer steps, >= 1 (and on SIGINT/SIGTERM
    and at the end)"""
    log_every: int = 50
    """optimizer steps between metric records"""
    dataset: list[str] = field(default_factory=list)
    """recorded dataset folders ([datasets/NAME, ...], made by task=record)"""
    agents_per_episode: int = 32
    """at most this many agents' sequences are kept per recorded episode (0: all)"""
    batch_size: int = 32
    """sequences per optimizer step"""
    seq_len: int = 32
    """steps per training sequence (truncated backpropagation through time)"""
    bc_lr: float = 1e-3
    """NAdam learning rate"""
    bc_valid: bool = True
    """also train the valid head (loss.valid_coef times the valid loss) in every behaviour-cloning
    step"""
    val_fraction: float = 0.05
    """fraction of the dataset's episodes held out to measure accuracy"""
    cache_mb: int = 4096
    """memory for the rendered demonstrations (float16 maps); a dataset that needs more stops with
    an error naming this key"""

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("batch_size", "seq_len", "cache_mb"):
            _at_least(key, getattr(self, key), 1)
        _at_least("agents_per_episode", self.agents_per_episode, 0)
        _fraction("val_fraction", self.val_fraction)
        if not self.bc_lr > 0:
            raise ConfigError(f"learner.bc_lr={self.bc_lr}: expected a learning rate > 0")


@dataclass
class DaggerConfig(BCConfig):
    """DAgger: the policy acts, the expert= planner labels every state, and the network imitates
    on what it visits (primal2.learn.dagger)."""

    name: str = "dagger"
    checkpoint_every: int = 20
    """write checkpoints/latest.pt every this many collected episodes, >= 1"""
    log_every: int = 5
    """collected episodes between metric records"""
    worlds: TrainingWorldsConfig = field(
        default_factory=lambda: TrainingWorldsConfig(team_range=[8, 256], warehouse_fraction=0.5)
    )
    """the randomized worlds and teams the policy plays"""
    episode_steps: int = 256
    """length of a collected episode"""
    dagger_buffer: int = 2048
    """labelled agent sequences kept (the oldest go first)"""
    dagger_beta: float = 0.0
    """probability that an agent takes the expert's action instead of the policy's"""
    dagger_decay: float = 0.999
    """dagger_beta is multiplied by this per collected episode"""
    dagger_steps: int = 8
    """behaviour-cloning steps per collected episode (on Ray, taken while the collectors play)"""
    dagger_workers: int = 1
    """Ray workers collecting episodes while the learner trains"""
    dataset_fraction: Optional[float] = None
    """fraction of the behaviour-cloning steps drawn from the recorded `dataset` rather than the
    collected buffer (None: in proportion to their active agent steps)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.worlds.check("learner.worlds")
        for key in ("episode_steps", "dagger_buffer", "dagger_steps", "dagger_workers"):
            _at_least(key, getattr(self, key), 1)
        _fraction("dagger_beta", self.dagger_beta)
        _fraction("dagger_decay", self.dagger_decay, closed_low=False)
        if self.dataset_fraction is not None:
            _fraction("dataset_fraction", self.dataset_fraction)
