"""The root config: it composes each layer's schema and registers them in Hydra's ConfigStore.

Every key lives beside the layer that uses it (``primal2/env/config.py``,
``primal2/policy/config.py``, ``primal2/planners/config.py``, ``primal2/data/config.py``,
``primal2/learn/config.py``, ``primal2/viz/config.py``, ``primal2/eval/config.py``,
``primal2/tasks/config.py``, and ``ray.*`` in :mod:`primal2.parallel`); the YAML files under
``conf/`` only select and override. A typo (``env.densty=0.5``) or a wrong type fails at compose
time with the key's name, and an impossible value (``env.num_agents=0``) when the composed config
becomes these dataclasses (:func:`to_config`), before a task starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue

from primal2.data.config import DatasetConfig
from primal2.env.config import (
    ConventionsConfig,
    EnvConfig,
    MazeEnvConfig,
    MovingAIEnvConfig,
    ObservationConfig,
    RewardConfig,
    WarehouseEnvConfig,
)
from primal2.errors import ConfigError
from primal2.eval.config import SuiteConfig
from primal2.learn.config import A3CConfig, BCConfig, DaggerConfig, LearnerConfig
from primal2.parallel import RayConfig
from primal2.planners.config import (
    CBSHConfig,
    GreedyPlannerConfig,
    ODrMStarConfig,
    PBSConfig,
    PIBTConfig,
    PlannerConfig,
    PolicyPlannerConfig,
    RandomPlannerConfig,
)
from primal2.policy.config import PolicyConfig
from primal2.tasks.config import (
    AverageTaskConfig,
    EvaluateTaskConfig,
    ExportTaskConfig,
    RecordConfig,
    RecordTaskConfig,
    ReplayConfig,
    ReplayTaskConfig,
    ReportTaskConfig,
    RolloutTaskConfig,
    TaskConfig,
    TrainTaskConfig,
)
from primal2.viz.config import VizConfig


@dataclass
class Config:
    """The root of every composed config."""

    env: EnvConfig = MISSING
    """the world and its team (an env/ option: maze, movingai, warehouse)"""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """the observation channels (an observation/ option)"""
    conventions: ConventionsConfig = field(default_factory=ConventionsConfig)
    """the corridor conventions of the valid-action masks"""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """the reward constants"""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """the network's widths (a policy/ option)"""
    learner: LearnerConfig = MISSING
    """training (task=train; a learner/ option: a3c, bc, dagger; the +experiment= files)"""
    planner: PlannerConfig = MISSING
    """who acts in rollouts and evaluations (a planner/ option)"""
    expert: Optional[PlannerConfig] = None
    """the planner that records demonstrations and labels imitation (an expert/ option)"""
    task: TaskConfig = MISSING
    """which job runs (a task/ option)"""
    suite: Optional[SuiteConfig] = None
    """the test suite of task=evaluate (a suite/ option)"""
    record: RecordConfig = field(default_factory=RecordConfig)
    """what a rollout writes"""
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    """the demonstrations of task=record"""
    ray: RayConfig = field(default_factory=RayConfig)
    """where parallel work runs"""
    viz: VizConfig = field(default_factory=VizConfig)
    """what rerun recordings show"""
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    """task=replay's output"""
    path: Optional[str] = None
    """the file or folder a task reads (task=replay path=FILE.mcap|FILE.rrd, task=report path=DIR)"""


#: ``group -> {option schema name: schema}``; the YAML option ``conf/GROUP/X.yaml`` starts with
#: ``defaults: [SCHEMA NAME]``. A planner schema serves both ``planner=`` and ``expert=``.
_PLANNERS = {
    "base_random": RandomPlannerConfig,
    "base_greedy": GreedyPlannerConfig,
    "base_pibt": PIBTConfig,
    "base_cbsh": CBSHConfig,
    "base_pbs": PBSConfig,
    "base_odrmstar": ODrMStarConfig,
    "base_primal2": PolicyPlannerConfig,
}
SCHEMAS: dict[str, dict[str, type]] = {
    "env": {
        "base_maze": MazeEnvConfig,
        "base_movingai": MovingAIEnvConfig,
        "base_warehouse": WarehouseEnvConfig,
    },
    "observation": {"base_observation": ObservationConfig},
    "policy": {"base_policy": PolicyConfig},
    "learner": {"base_a3c": A3CConfig, "base_bc": BCConfig, "base_dagger": DaggerConfig},
    "planner": _PLANNERS,
    "expert": _PLANNERS,
    "suite": {"base_suite": SuiteConfig},
    "task": {
        "base_rollout": RolloutTaskConfig,
        "base_train": TrainTaskConfig,
        "base_record": RecordTaskConfig,
        "base_replay": ReplayTaskConfig,
        "base_evaluate": EvaluateTaskConfig,
        "base_report": ReportTaskConfig,
        "base_export": ExportTaskConfig,
        "base_average": AverageTaskConfig,
    },
}


def register_configs() -> None:
    """Register every schema in Hydra's ConfigStore (idempotent; runs once, on import)."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for group, options in SCHEMAS.items():
        for name, node in options.items():
            cs.store(group=group, name=name, node=node)


def to_config(cfg: DictConfig | Config) -> Config:
    """The composed config as the typed :class:`Config` (every node its layer's dataclass, every
    value checked by the schemas' ``__post_init__``).

    Raises:
        ConfigError: an impossible value, naming its key.
    """
    if isinstance(cfg, Config):
        return cfg
    try:
        out: Any = OmegaConf.to_object(cfg)
    except MissingMandatoryValue as e:
        raise ConfigError(f"{e.full_key} is required: give {e.full_key}=...") from None
    return out


register_configs()
