"""The one Planner interface, and the planner registry.

Every planner, centralized or learned, answers one question: given the environment (its grid and
current state: positions, goals, next goals where known) and a time budget, what is the next joint
action ``(N,)``? Planners read ``env.grid`` and ``env.state`` (and, if learned,
``env.observe()`` / ``env.valid_actions()``) and never change the environment.

A planner registers itself under a name with :func:`register_planner`, with its schema (a
:class:`~primal2.planners.config.PlannerConfig` subclass); ``planner=NAME`` in the config picks it,
and the ``planner.*`` keys reach its constructor as that dataclass.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from primal2.env.config import Mode
from primal2.errors import ConfigError
from primal2.planners.config import PlannerConfig

if TYPE_CHECKING:
    from primal2.env.environment import Environment

_REGISTRY: dict[str, type[Planner]] = {}


class Planner(ABC):
    """Base class of every planner.

    Attributes:
        name: the registry name.
        modes: the env modes the planner can serve.
        last_info: diagnostics of the latest :meth:`act` (e.g. ``timed_out``), for the summary.
        centralized: plans the joint paths of the whole team; the relaxed one-shot success
            metric then plans random 95 % subsets of the team (:mod:`primal2.eval.metrics`).
    """

    name: ClassVar[str] = ""
    schema: ClassVar[type[PlannerConfig]] = PlannerConfig
    modes: ClassVar[frozenset[Mode]] = frozenset(Mode)
    centralized: ClassVar[bool] = False

    def __init__(self, cfg: PlannerConfig | None = None):
        """``cfg``: the planner's config (its :attr:`schema`'s defaults if None)."""
        if cfg is None:
            cfg = self.schema(name=self.name)
        elif not isinstance(cfg, self.schema):
            raise ConfigError(
                f"planner={self.name} takes a {self.schema.__name__}, not a {type(cfg).__name__}"
            )
        self.cfg = cfg
        self.last_info: dict = {}

    def reset(self, env: Environment) -> None:
        """Called once before an episode; check the mode and precompute what the planner needs."""
        if env.mode not in self.modes:
            served = ", ".join(sorted(m.value for m in self.modes))
            raise ConfigError(
                f"planner={self.name} cannot serve env.mode={env.mode.value} (it serves: {served})"
            )

    @property
    def gave_up(self) -> bool:
        """The latest :meth:`act` timed out or proved its instance unsolvable, and answered
        "everyone waits" instead of a plan."""
        return bool(self.last_info.get("timed_out") or self.last_info.get("failed"))

    @abstractmethod
    def act(self, env: Environment, budget: float) -> np.ndarray:
        """The next joint action.

        Args:
            env: the environment, read only.
            budget: seconds this call may take.

        Returns:
            ``(N,)`` int64 actions in 0..4.
        """


def register_planner(name: str, schema: type[PlannerConfig]):
    """Class decorator: make a planner available as ``planner=name``, configured by ``schema``."""

    def deco(cls: type[Planner]) -> type[Planner]:
        cls.name = name
        cls.schema = schema
        _REGISTRY[name] = cls
        return cls

    return deco


#: Built-in planners and the module that registers each, imported only when asked for (the
#: learned planners import torch, which costs seconds in every fresh worker process).
BUILTIN = {
    "random": "simple",
    "greedy": "simple",
    "pibt": "pibt",
    "odrmstar": "odrmstar",
    "cbsh": "cbsh",
    "pbs": "pbs",
    "primal2": "learned",
    "primal": "learned",
}


def planner_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_planner(cfg: PlannerConfig) -> Planner:
    """Build the planner named by ``cfg.name``, raising a clear error for an unknown name."""
    name = cfg.name
    if name not in _REGISTRY and name in BUILTIN:
        importlib.import_module(f"primal2.planners.{BUILTIN[name]}")
    if name not in _REGISTRY:
        _load_builtin()
    if name not in _REGISTRY:
        raise ConfigError(f"unknown planner {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](cfg)


def _load_builtin() -> None:
    # Importing the modules runs their @register_planner decorators.
    for module in sorted(set(BUILTIN.values())):
        importlib.import_module(f"primal2.planners.{module}")
