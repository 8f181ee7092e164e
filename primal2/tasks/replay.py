"""``task=replay path=FILE``: an episode in the rerun viewer.

``python -m primal2 task=replay path=FILE.mcap`` converts the episode to ``FILE.rrd`` (or
``replay.output``) and opens the rerun viewer on it when a display is available;
``path=FILE.rrd`` opens an existing recording. ``replay.spawn=false`` only writes the file.
Without a display, view the file elsewhere with ``rerun FILE.rrd``, or in a browser with
``rerun --web-viewer FILE.rrd``.

Nothing is written over what it must not be: never over the episode itself; an existing
``replay.output`` only with ``replay.overwrite=true``; and the default ``FILE.rrd``, which is
derived from ``FILE.mcap``, is replaced when it is a primal2 recording (an earlier replay or the
rollout's own), while any other file there is refused unless ``replay.overwrite=true``. The
recording is written to a temporary file and renamed, so a failed conversion leaves nothing.

The LAST stdout line is one JSON object: ``path``, ``rrd``, ``converted``, ``spawned``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from primal2.config import Config
from primal2.data.episode_file import read_episode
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


def rrd_application(path: Path) -> str | None:
    """The application id of the rerun recording ``path``, or None if it is not one."""
    from rerun.chunk import RrdReader

    try:
        recordings = RrdReader(str(path)).recordings()
    except (OSError, ValueError, RuntimeError):
        return None
    return str(recordings[0].application_id) if recordings else None


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file (through links too)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def output_path(src: Path, output: str | None, overwrite: bool) -> Path:
    """Where the recording of the episode ``src`` goes (see the module docstring).

    Raises:
        ConfigError: the output is the episode itself, a folder, or a file it may not replace;
            the message names both paths or the key that allows it.
    """
    rrd = Path(output) if output else src.with_suffix(".rrd")
    key = f"replay.output={rrd}" if output else f"{rrd} (the default replay.output)"
    if _same_file(rrd, src):
        raise ConfigError(
            f"{key} is the episode being replayed ({src}); give another replay.output"
        )
    if rrd.is_dir():
        raise ConfigError(f"{key} is a folder; give a .rrd file")
    if not rrd.exists() or overwrite:
        return rrd
    if output:
        raise ConfigError(
            f"{key} exists; pass replay.overwrite=true to replace it, or another replay.output"
        )
    if rrd_application(rrd) != "primal2":
        raise ConfigError(
            f"{key} exists and is not a primal2 recording; pass replay.output=OTHER.rrd, or "
            "replay.overwrite=true to replace it"
        )
    return rrd


def spawn_viewer(path: Path) -> subprocess.Popen:
    """Start the rerun viewer on ``path`` in its own session (it outlives this process)."""
    return subprocess.Popen(
        [sys.executable, "-m", "rerun_cli", str(path)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def run(cfg: Config) -> dict:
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
        rrd = output_path(src, cfg.replay.output, cfg.replay.overwrite)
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
