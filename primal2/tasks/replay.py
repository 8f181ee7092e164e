"""``task=replay path=FILE``: an episode in the rerun viewer.

``python -m primal2 task=replay path=FILE.mcap`` converts the episode to ``FILE.rrd`` (or
``replay.output``) and opens the rerun viewer on it when a display is available;
``path=FILE.rrd`` opens an existing recording. ``replay.spawn=false`` only writes the file.
Without a display, view the file elsewhere with ``rerun FILE.rrd``, or in a browser with
``rerun --web-viewer FILE.rrd``.

The LAST stdout line is one JSON object: ``path``, ``rrd``, ``converted``, ``spawned``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from primal2.data.episode import read_episode
from primal2.errors import ConfigError, EpisodeFormatError
from primal2.viz.rerun_log import log_episode


def display_available() -> bool:
    """Whether a viewer window can be shown here (macOS, Windows, or an X11/Wayland display)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_rrd(path: Path) -> None:
    """Raise :class:`EpisodeFormatError` unless ``path`` is a readable rerun recording."""
    from rerun.chunk import RrdReader

    try:
        if not RrdReader(str(path)).recordings():
            raise EpisodeFormatError(f"{path}: a rerun file without a recording")
    except (OSError, ValueError, RuntimeError) as e:
        raise EpisodeFormatError(f"{path}: not a readable rerun recording ({e})") from None


def spawn_viewer(path: Path) -> subprocess.Popen:
    """Start the rerun viewer on ``path`` in its own session (it outlives this process)."""
    return subprocess.Popen(
        [sys.executable, "-m", "rerun_cli", str(path)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def run(cfg: Any) -> dict:
    if not cfg.path:
        raise ConfigError("task=replay needs path=FILE (an episode .mcap or a .rrd recording)")
    src = Path(cfg.path)
    if not src.exists():
        raise EpisodeFormatError(f"{src}: no such file")
    if src.is_dir():
        raise EpisodeFormatError(f"{src}: a folder; give one episode .mcap or .rrd file")
    converted = False
    if src.suffix == ".rrd":
        rrd = src
        check_rrd(rrd)
    elif src.suffix == ".mcap":
        rrd = Path(cfg.replay.output) if cfg.replay.output else src.with_suffix(".rrd")
        log_episode(read_episode(src), rrd, cfg.viz)
        converted = True
    else:
        raise EpisodeFormatError(f"{src}: expected an episode .mcap or a rerun .rrd file")
    spawned = False
    if cfg.replay.spawn and display_available():
        spawn_viewer(rrd)
        spawned = True
    if converted:
        print(f"rerun recording: {rrd}")
    if not spawned:
        why = "replay.spawn=false" if not cfg.replay.spawn else "no display here"
        print(f"{why}; view it with: rerun {rrd}   (in a browser: rerun --web-viewer {rrd})")
    out = {"path": str(src), "rrd": str(rrd), "converted": converted, "spawned": spawned}
    print(json.dumps(out))
    return out
