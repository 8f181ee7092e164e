"""The user guide's commands run (``scripts/doccheck.py``), one test per runnable block."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("doccheck", ROOT / "scripts" / "doccheck.py")
doccheck = importlib.util.module_from_spec(_spec)
sys.modules["doccheck"] = doccheck
_spec.loader.exec_module(doccheck)

BLOCKS, ERRORS = doccheck.collect()
RUNNABLE = [b for b in BLOCKS if b.runnable]


def test_every_block_has_a_valid_marker_and_every_link_a_target():
    assert ERRORS == []


def test_the_guide_has_runnable_blocks_on_every_page_that_shows_commands():
    assert len(RUNNABLE) >= 20
    for page in {b.path for b in BLOCKS}:
        assert any(b.runnable for b in BLOCKS if b.path == page) or page.name == "doccheck.md"


@pytest.mark.parametrize(
    "block",
    [pytest.param(b, id=b.id, marks=[pytest.mark.slow] if b.slow else []) for b in RUNNABLE],
)
def test_block_runs(block):
    outcome = doccheck.run_block(block)
    if outcome.status == "pending":
        pytest.skip(f"{block.id}: {outcome.detail}")
    assert outcome.status == "passed", f"{block.id}: {outcome.detail}"


# ------------------------------------------------------------------------------ the checker
PAGE = """# A page

```bash doccheck slow append="env.max_steps=8" timeout=30
python -m primal2 env.size=10 | tail -1
primal2 task=export \\
  env.size=12 > out.json
echo python -m primal2
```

```python doccheck needs=task:no_such_task,cmd:bash
print("never")
```

```bash
ls
```

```bash shown
ls
```

```bash doccheck colour=red needs=banana
ls
```

```text
not checked
```

[a link](missing.md) and [another](https://example.org) and ![img](img/nothing.png)
"""


def test_parse_markers_and_options(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(PAGE)
    blocks = doccheck.parse(page)
    assert [b.lang for b in blocks] == ["bash", "python", "bash", "bash", "bash"]
    first = blocks[0]
    assert first.runnable and first.slow and first.line == 3
    assert first.options == {"slow": "", "append": "env.max_steps=8", "timeout": "30"}
    assert first.code.startswith("python -m primal2 env.size=10 | tail -1\n")
    assert doccheck.missing(blocks[1]) == ["task:no_such_task"]


def test_marker_and_link_errors(tmp_path, monkeypatch):
    page = tmp_path / "page.md"
    page.write_text(PAGE)
    monkeypatch.setattr(doccheck, "ROOT", tmp_path)
    blocks = doccheck.parse(page)
    errors = [e for b in blocks for e in doccheck.marker_errors(b)]
    assert any("page.md:14: a bash block needs a marker" in e for e in errors)
    assert any("page.md:18: a shown block gives its reason" in e for e in errors)
    assert any("unknown option 'colour'" in e for e in errors)
    assert any("needs='banana'" in e for e in errors)
    links = doccheck.link_errors(page)
    assert len(links) == 2 and "missing.md" in links[0] and "img/nothing.png" in links[1]


def test_overrides_go_on_primal2_commands_before_pipes_and_redirections():
    code = (
        "python -m primal2 env.size=10 | tail -1\n"
        "primal2 task=export \\\n  env.size=12 > out.json\n"
        "echo python -m primal2\n"
        "  python -m primal2 -m planner=a,b && ls\n"
    )
    assert doccheck.with_overrides(code, "env.max_steps=8") == (
        "python -m primal2 env.size=10 env.max_steps=8 | tail -1\n"
        "primal2 task=export env.size=12 env.max_steps=8 > out.json\n"
        "echo python -m primal2\n"
        "  python -m primal2 -m planner=a,b env.max_steps=8 && ls\n"
    )


def test_a_failing_block_reports_its_output(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("```bash doccheck\necho to-stdout\nfalse\necho never\n```\n")
    (block,) = doccheck.parse(page)
    outcome = doccheck.run_block(block)
    assert outcome.status == "failed" and "exit code 1" in outcome.detail
    assert "to-stdout" in outcome.detail and "never" not in outcome.detail


@pytest.mark.slow
def test_the_observation_figure_script_draws_its_figure(tmp_path):
    import subprocess

    out = tmp_path / "observation.png"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "observation_figure.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
