"""Progress on stderr: plain lines when the stream is not a terminal, nothing when disabled."""

from __future__ import annotations

import io

from primal2.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_that_is_not_a_terminal_gets_plain_lines_with_the_figures():
    out = io.StringIO()
    with Progress(total=4, desc="rollout", unit="step", stream=out, interval=3600) as bar:
        for _ in range(4):
            bar.update(1, goals_per_step=0.5)
    lines = out.getvalue().splitlines()
    # The first update and the last (the count reached its total) print; none between them.
    assert len(lines) == 2
    assert lines[0].startswith("rollout: 1/4 step [")
    assert lines[1].startswith("rollout: 4/4 step [") and lines[1].endswith("goals_per_step=0.5")
    assert "\r" not in out.getvalue()


def test_close_prints_the_final_count_once():
    out = io.StringIO()
    bar = Progress(desc="train", unit="episode", stream=out, interval=3600)
    bar.update(1, loss=1.25)
    bar.update(2, loss=0.75)
    bar.close()
    bar.close()
    lines = out.getvalue().splitlines()
    assert [line.split(" [")[0] for line in lines] == ["train: 1 episode", "train: 3 episode"]
    assert lines[1].endswith("loss=0.75")


def test_disabled_prints_nothing_but_still_counts():
    out = io.StringIO()
    with Progress(total=2, stream=out, enabled=False) as bar:
        bar.update(2, x=1)
        bar.note("hello")
    assert out.getvalue() == "" and bar.n == 2 and bar.figures == {"x": 1}


def test_a_terminal_gets_a_redrawn_bar_and_notes_above_it():
    out = _Terminal()
    with Progress(total=3, desc="evaluate", unit="cell", stream=out) as bar:
        bar.update(1, cells_left=2)
        bar.note("compiling kernels")
    text = out.getvalue()
    assert "\r" in text and "compiling kernels" in text and "cells_left=2" in text


def test_a_job_shorter_than_the_delay_prints_nothing():
    out = io.StringIO()
    with Progress(total=3, desc="rollout", stream=out, interval=0, delay=3600) as bar:
        bar.update(3, goals=2)
    assert out.getvalue() == "" and bar.n == 3


def test_an_error_leaves_no_final_count_after_it():
    out = io.StringIO()
    try:
        with Progress(desc="rollout", stream=out, interval=3600) as bar:
            bar.update(1)
            bar.update(1)
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert [line.split(" [")[0] for line in out.getvalue().splitlines()] == ["rollout: 1 it"]


def test_a_plain_log_gets_no_line_before_anything_is_counted():
    out = io.StringIO()
    bar = Progress(total=4, desc="evaluate", unit="scenario", stream=out, interval=3600)
    bar.set(cells="0/2")
    assert out.getvalue() == ""
    bar.update(1, cells="1/2")
    assert out.getvalue().startswith("evaluate: 1/4 scenario [")
