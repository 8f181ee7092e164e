"""The viz layer's schema: what a rerun recording shows (``viz``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class VizConfig:
    """What a rerun recording (``.rrd``) shows besides the world, agents and goals."""

    trail: int = 8
    """steps of past positions drawn behind each agent (0: none)"""
    goal_lines: bool = False
    """draw a line from each agent to its goal"""
    corridors: bool = True
    """overlay corridor cells, endpoints and decision points"""
