"""User-facing errors.

A :class:`Primal2Error` is a mistake in what the user gave us (a file, a config value, a checkpoint).
The command line prints its message on one line, without a traceback, and exits with status 2.
"""

from __future__ import annotations


class Primal2Error(Exception):
    """A user error whose message names the file, line, key or value at fault."""


class ConfigError(Primal2Error):
    """An impossible or inconsistent configuration value."""


class MapFormatError(Primal2Error):
    """A malformed moving.ai ``.map`` or ``.scen`` file."""


class EpisodeFormatError(Primal2Error):
    """A missing, truncated, corrupt or foreign episode (MCAP) file."""


class CheckpointError(Primal2Error):
    """A missing, corrupt or mismatched policy checkpoint (``.pt``) file."""
