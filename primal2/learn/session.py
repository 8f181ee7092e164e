"""What every training run shares: the network and optimizer, budgets, checkpoints, metrics and
signals.

Checkpoints go to ``RUN_DIR/checkpoints/latest.pt`` every ``learner.checkpoint_every`` episodes,
on SIGINT/SIGTERM and at the end (``final.pt`` too). ``learner.resume=true`` continues from
``latest.pt`` of the same run dir: the network, the optimizer state, the episode count and the
training time spent so far, so that the budgets and the learning-rate schedule continue exactly. A
run killed with SIGKILL resumes from its last periodic checkpoint.

A fresh run refuses a run dir that holds an earlier run's outputs unless ``learner.overwrite=true``
(:mod:`primal2.learn.preflight`); the checks come before anything is written.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

import torch

from primal2.config import Config
from primal2.errors import ConfigError
from primal2.learn.preflight import check_run_dir, clear_outputs
from primal2.learn.training_log import MetricsLog, plot_curves
from primal2.models import resolve_checkpoint
from primal2.plain import plain
from primal2.policy.checkpoint import load_checkpoint, save_checkpoint
from primal2.policy.device import resolve_device
from primal2.policy.losses import make_optimizer
from primal2.policy.net import Primal2Net, make_training_net

#: builds the optimizer of a network
OptimizerFactory = Callable[[Primal2Net], torch.optim.Optimizer]


class TrainingSession:
    """The state of one training run.

    Args:
        cfg: the typed config (``learner``, ``policy``, ``observation``, ...), kept in every
            checkpoint as plain data.
        out_dir: the run dir.
        optimizer_factory: builds the optimizer for a network (default: the A3C NAdam schedule).

    Raises:
        ConfigError: a fresh run in a run dir that holds an earlier run
            (:mod:`primal2.learn.preflight`), a resume without a checkpoint, or a
            ``learner.device`` this machine does not have; nothing has been written then.

    Attributes:
        device: where the network and the optimizer live (``learner.device``); checkpoints
            load on any device (they are read onto the CPU, then moved).
    """

    def __init__(
        self,
        cfg: Config,
        out_dir: str | Path,
        optimizer_factory: OptimizerFactory | None = None,
    ):
        self.cfg = cfg
        self.learner = cfg.learner
        self.dir = Path(out_dir)
        earlier = check_run_dir(self.dir, self.learner)
        self.device = resolve_device(self.learner.device, "learner.device")
        self.ckpt_dir = self.dir / "checkpoints"
        # The initial weights follow learner.seed, as the worlds and the sampling do.
        torch.manual_seed(self.learner.seed)
        self.net = make_training_net(cfg.policy, cfg.observation, self.learner.precision)
        self.episode = 0
        elapsed = 0.0
        self.extra: dict = {}
        latest = self.ckpt_dir / "latest.pt"
        make_opt = optimizer_factory or (lambda net: make_optimizer(net, self.learner.loss))
        if self.learner.resume:
            if not latest.exists():
                raise ConfigError(
                    f"learner.resume=true but {latest} does not exist (rerun with the same "
                    "hydra.run.dir as the run to continue)"
                )
            ck = load_checkpoint(latest, cfg.observation, cfg.policy)
            self.net.load_state_dict(ck.net_state)
            self.net.to(self.device)
            self.optimizer = make_opt(self.net)
            ck.restore_optimizer(self.optimizer)
            self.episode = int(ck.episode)
            self.extra = dict(ck.extra)
            elapsed = float(self.extra.get("elapsed", 0.0))
        else:
            if self.learner.init:
                init = resolve_checkpoint(self.learner.init)
                ck = load_checkpoint(init, cfg.observation, cfg.policy)
                self.net.load_state_dict(ck.net_state)
            self.net.to(self.device)
            self.optimizer = make_opt(self.net)
        # learner.overwrite=true: the earlier run goes only once this one could start.
        clear_outputs(earlier)
        self.metrics = MetricsLog(
            self.dir, tensorboard=self.learner.tensorboard, start_time=elapsed
        )
        self.stop_requested = False
        self._old_handlers: dict = {}

    # ---------------------------------------------------------------------------------- budgets
    def out_of_budget(self) -> bool:
        if self.stop_requested or self.episode >= self.learner.max_episodes:
            return True
        minutes = self.learner.max_minutes
        return minutes is not None and self.metrics.elapsed >= 60.0 * minutes

    def remaining_episodes(self) -> int:
        return max(self.learner.max_episodes - self.episode, 0)

    def weights(self) -> dict:
        """A CPU copy of the network's weights, for the workers (which run on the CPU)."""
        return {k: v.detach().to("cpu", copy=True) for k, v in self.net.state_dict().items()}

    # ---------------------------------------------------------------------------------- signals
    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM ask the loop to stop; the run then checkpoints and exits."""

        def handler(signum, frame):
            self.stop_requested = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, handler)

    def restore_signal_handlers(self) -> None:
        for sig, h in self._old_handlers.items():
            signal.signal(sig, h)
        self._old_handlers = {}

    # ---------------------------------------------------------------------------------- files
    def checkpoint(self, name: str = "latest") -> Path:
        extra = {**self.extra, "elapsed": self.metrics.elapsed}
        return save_checkpoint(
            self.ckpt_dir / f"{name}.pt",
            self.net,
            self.optimizer,
            self.episode,
            plain(self.cfg),
            extra,
        )

    def close(self, keep: bool) -> None:
        """End a run that failed: write ``latest.pt`` if ``keep`` (it trained something), and
        close the metrics; no ``final.pt``."""
        if keep:
            self.checkpoint("latest")
        self.metrics.close()

    def finish(self, plot: bool = True) -> Path:
        """Write ``latest.pt`` and ``final.pt``, close the metrics, draw the curves."""
        self.checkpoint("latest")
        path = self.checkpoint("final")
        self.metrics.close()
        if plot:
            plot_curves(self.metrics.path, self.dir / "training_curves.png")
        return path
