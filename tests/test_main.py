"""The command line's own checks of group options, before Hydra composes anything."""

from __future__ import annotations

import subprocess
import sys

from primal2.__main__ import unknown_option


def test_known_options_pass():
    assert (
        unknown_option(["planner=greedy", "env=maze", "env.size=10", "+experiment=primal2"]) is None
    )
    assert unknown_option(["-m", "planner=greedy,pibt", "hydra/launcher=basic"]) is None


def test_unknown_option_is_named_with_the_known_ones():
    msg = unknown_option(["planner=nosuchplanner"])
    assert "unknown planner 'nosuchplanner'" in msg and "greedy" in msg
    assert "experiment 'nope'" in unknown_option(["+experiment=nope"])
    assert "'foo'" in unknown_option(["planner=greedy,foo"])


def test_cli_unknown_planner_is_one_line_exit_2():
    out = subprocess.run(
        [sys.executable, "-m", "primal2", "planner=nosuchplanner"], capture_output=True, text=True
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "nosuchplanner" in lines[0]
    assert "Traceback" not in out.stderr
