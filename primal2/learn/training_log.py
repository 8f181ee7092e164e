"""Training metrics: a JSONL file, TensorBoard scalars and a PNG of the curves.

Every record is one JSON object per line in ``metrics.jsonl`` with at least ``episode`` (the global
episode count), ``kind`` (``rl``, ``il``, ``bc``, ``dagger``, ``train``, ...) and ``time``
(seconds since the run started); the other keys are the measured values (reward, episode length,
valid rate, throughput, losses, episodes/min). The same values go to TensorBoard under
``KIND/KEY`` (``RUN_DIR/tb``; ``tensorboard --logdir outputs``). Records of text, such as the Ray
node each worker ran on (kind ``worker``), go to the JSONL file only.
"""

from __future__ import annotations

import json
import math
import time
from collections import defaultdict
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter


class MetricsLog:
    """Appends training records to ``DIR/metrics.jsonl`` and TensorBoard event files in ``DIR/tb``.

    Args:
        out_dir: the run dir.
        tensorboard: also write TensorBoard events.
        start_time: seconds already spent in earlier sittings (resumed runs).
    """

    def __init__(self, out_dir: str | Path, tensorboard: bool = True, start_time: float = 0.0):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "metrics.jsonl"
        self._file = open(self.path, "a")
        self._t0 = time.monotonic() - start_time
        # flush_secs: events reach the file within seconds, so a run can be watched live.
        self._tb = SummaryWriter(str(self.dir / "tb"), flush_secs=10) if tensorboard else None

    @property
    def elapsed(self) -> float:
        """Seconds of training, earlier sittings included."""
        return time.monotonic() - self._t0

    def log(self, episode: int, kind: str, values: dict) -> None:
        rec = {"episode": int(episode), "kind": kind, "time": round(self.elapsed, 3)}
        for k, v in values.items():
            if v is None:
                continue
            v = float(v)
            if math.isfinite(v):
                rec[k] = v
                if self._tb is not None:
                    self._tb.add_scalar(f"{kind}/{k}", v, episode)
        self._file.write(json.dumps(rec) + "\n")
        self._file.flush()

    def log_info(self, episode: int, kind: str, values: dict[str, str | int | float]) -> None:
        """A record of text and numbers (e.g. a worker's Ray node), to the JSONL file only."""
        rec = {"episode": int(episode), "kind": kind, "time": round(self.elapsed, 3), **values}
        self._file.write(json.dumps(rec) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(path: str | Path) -> list[dict]:
    """The records of a ``metrics.jsonl`` (a torn last line, from a kill, is skipped)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def plot_curves(metrics_path: str | Path, out_png: str | Path, smooth: int = 20) -> Path:
    """Draw the training curves of a ``metrics.jsonl`` into a PNG (one panel per key).

    Curves are moving averages over ``smooth`` records of the same kind.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    recs = read_metrics(metrics_path)
    series: dict[str, dict[str, tuple[list, list]]] = defaultdict(
        lambda: defaultdict(lambda: ([], []))
    )
    for r in recs:
        for k, v in r.items():
            # Text records (a worker's node) and counters of workers are no curves.
            if k in ("episode", "kind", "time") or r["kind"] == "worker":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                continue
            xs, ys = series[k][r["kind"]]
            xs.append(r["episode"])
            ys.append(v)
    keys = sorted(series)
    out_png = Path(out_png)
    if not keys:
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, "no metrics yet", ha="center", va="center")
        ax.set_axis_off()
        fig.savefig(out_png, dpi=100)
        plt.close(fig)
        return out_png
    cols = 3
    rows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    for ax, key in zip(axes.ravel(), keys, strict=False):
        for kind, (xs, ys) in sorted(series[key].items()):
            y = np.asarray(ys, dtype=float)
            if len(y) >= smooth > 1:
                y = np.convolve(y, np.ones(smooth) / smooth, mode="valid")
                x = np.asarray(xs[smooth - 1 :])
            else:
                x = np.asarray(xs)
            ax.plot(x, y, label=kind, lw=1.2)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("episode", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(keys) :]:
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
