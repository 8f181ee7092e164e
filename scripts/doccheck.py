#!/usr/bin/env python
"""Run the command blocks of the user guide (``docs/*.md``), so that the docs cannot rot.

Every fenced block whose language is a shell (``bash``, ``sh``, ``console``, ``shell``) or
``python`` carries a marker after the language, in its info string:

- ``doccheck``: the block is run. Options (``key=value``, quoted with ``"..."`` when they hold
  spaces) may follow:

  - ``slow``: run only with ``--slow`` (``tests/test_docs.py`` marks it ``slow``);
  - ``needs=WHAT[,WHAT]``: run only once everything named exists, else reported as pending:
    ``task:NAME`` (a ``task=`` in ``primal2.tasks.TASKS`` with its module), ``planner:NAME`` (a
    registered planner), ``conf:GROUP/NAME`` (``conf/GROUP/NAME.yaml``), ``module:NAME`` (an
    importable module), ``cmd:NAME`` (a program on ``PATH``), ``path:PATH`` (a file or folder,
    relative to the repository);
  - ``append="OVERRIDES"``: appended to every ``python -m primal2`` / ``primal2`` command of the
    block (before any pipe, ``&&``, ``;`` or redirection), to run it with a tiny budget, e.g.
    ``append="env.max_steps=8 env.num_agents=4"``; Hydra takes the last value of a key;
  - ``timeout=SECONDS`` (default 300).

- ``shown reason="..."``: shown only, never run; the reason says what runs it instead (CI's
  install step, a display, a cluster).

A ``doccheck`` block runs as one ``bash -euo pipefail`` script (``python`` blocks with this
interpreter) in a fresh empty folder, with this interpreter's ``bin`` first on ``PATH``; blocks
do not share files. It passes when it exits with 0.

The check also fails on a shell or python block without a marker, an unknown option, and a
relative link (``[text](path)``) to a file that does not exist.

Usage: ``python scripts/doccheck.py [--slow] [--list] [FILE.md ...]`` (default: every page of
``docs/``). Exit code 0 when every block that ran passed and no marker or link is wrong.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SHELLS = ("bash", "sh", "console", "shell")
LANGUAGES = (*SHELLS, "python")
OPTIONS = {"slow", "needs", "append", "timeout", "reason"}
FENCE = re.compile(r"^(\s*)(```+|~~~+)(.*)$")
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
PRIMAL2_CMD = re.compile(r"^(\s*)((?:python3?|\S*/python3?) -m primal2|primal2)(\s|$)")
SEPARATORS = re.compile(r"\s(\||&&|\|\||;|>|>>|2>|2>&1)\s")


@dataclass
class Block:
    """One fenced block of a page."""

    path: Path
    line: int
    lang: str
    marker: str | None
    options: dict[str, str] = field(default_factory=dict)
    code: str = ""

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"

    @property
    def runnable(self) -> bool:
        return self.marker == "doccheck"

    @property
    def slow(self) -> bool:
        return "slow" in self.options


def parse(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown page (only those whose language we check)."""
    blocks: list[Block] = []
    lines = Path(path).read_text().splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = m.groups()
        words = shlex.split(info.strip()) if info.strip() else []
        start = i + 1
        body = []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i][len(indent) :] if lines[i].startswith(indent) else lines[i])
            i += 1
        i += 1
        if not words or words[0] not in LANGUAGES:
            continue
        marker = words[1] if len(words) > 1 else None
        options = {}
        for w in words[2:]:
            key, _, value = w.partition("=")
            options[key] = value
        blocks.append(Block(Path(path), start, words[0], marker, options, "\n".join(body) + "\n"))
    return blocks


def pages(files: list[str] | None = None) -> list[Path]:
    if files:
        return [Path(f).resolve() for f in files]
    return sorted(DOCS.rglob("*.md"))


def marker_errors(block: Block) -> list[str]:
    """What is wrong with a block's marker (empty when fine)."""
    if block.marker not in ("doccheck", "shown"):
        return [
            f"{block.id}: a {block.lang} block needs a marker: '{block.lang} doccheck ...' "
            f"or '{block.lang} shown reason=\"...\"'"
        ]
    errors = [f"{block.id}: unknown option {k!r}" for k in block.options if k not in OPTIONS]
    if block.marker == "shown" and not block.options.get("reason"):
        errors.append(f'{block.id}: a shown block gives its reason="..."')
    if "timeout" in block.options and not block.options["timeout"].isdigit():
        errors.append(f"{block.id}: timeout={block.options['timeout']!r} is not whole seconds")
    for need in _needs(block):
        kind, _, name = need.partition(":")
        if kind not in _CHECKS or not name:
            errors.append(f"{block.id}: needs={need!r}: expected one of {', '.join(_CHECKS)}:NAME")
    return errors


def link_errors(path: Path) -> list[str]:
    """Relative links of a page that lead nowhere."""
    errors = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        for m in LINK.finditer(line):
            target = (m.group(1) or m.group(2)).split("#")[0]
            if not target or re.match(r"^[a-z]+:", target):
                continue
            if not (path.parent / target).exists():
                errors.append(f"{path.relative_to(ROOT)}:{n}: link to a missing file {target!r}")
    return errors


# ------------------------------------------------------------------------------------- needs
def _task(name: str) -> bool:
    from primal2.tasks import TASKS

    return name in TASKS and importlib.util.find_spec(f"primal2.tasks.{name}") is not None


def _planner(name: str) -> bool:
    from primal2.planners.base import planner_names

    return name in planner_names()


def _module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


_CHECKS = {
    "task": _task,
    "planner": _planner,
    "conf": lambda name: (ROOT / "conf" / f"{name}.yaml").exists(),
    "module": _module,
    "cmd": lambda name: shutil.which(name) is not None,
    "path": lambda name: (ROOT / name).exists(),
}


def _needs(block: Block) -> list[str]:
    raw = block.options.get("needs", "")
    return [n for n in raw.split(",") if n]


def missing(block: Block) -> list[str]:
    """The ``needs=`` items of a block that do not exist yet."""
    out = []
    for need in _needs(block):
        kind, _, name = need.partition(":")
        check = _CHECKS.get(kind)
        if check is None or not check(name):
            out.append(need)
    return out


# ------------------------------------------------------------------------------------- running
def with_overrides(code: str, overrides: str) -> str:
    """Append ``overrides`` to every primal2 command of a shell script (before any pipe,
    ``&&``, ``;`` or redirection), following ``\\`` line continuations."""
    if not overrides:
        return code
    lines = code.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        j = i
        while lines[j].rstrip().endswith("\\") and j + 1 < len(lines):
            j += 1
        logical = " ".join(ln.rstrip().rstrip("\\").strip() for ln in lines[i : j + 1])
        if PRIMAL2_CMD.match(logical):
            indent = lines[i][: len(lines[i]) - len(lines[i].lstrip())]
            m = SEPARATORS.search(logical)
            cut = m.start() if m else len(logical)
            logical = f"{logical[:cut].rstrip()} {overrides}{logical[cut:]}"
            out.append(indent + logical.strip())
        else:
            out.extend(lines[i : j + 1])
        i = j + 1
    return "\n".join(out) + "\n"


@dataclass
class Outcome:
    block: Block
    status: str  # passed, failed, pending, skipped
    detail: str = ""
    seconds: float = 0.0


def run_block(block: Block, workdir: Path | None = None) -> Outcome:
    """Run one ``doccheck`` block in a fresh folder and report how it went."""
    absent = missing(block)
    if absent:
        return Outcome(block, "pending", f"needs {', '.join(absent)}")
    timeout = int(block.options.get("timeout", 300))
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with tempfile.TemporaryDirectory(prefix="doccheck-") as tmp:
        cwd = Path(workdir or tmp)
        if block.lang == "python":
            script = cwd / "block.py"
            script.write_text(block.code)
            cmd = [sys.executable, str(script)]
        else:
            code = with_overrides(block.code, block.options.get("append", ""))
            cmd = ["bash", "-euo", "pipefail", "-c", code]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(
                cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired as e:
            out = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
            return Outcome(block, "failed", f"timed out after {timeout} s\n{out[-3000:]}", timeout)
        dt = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stdout[-2000:] + "\n" + proc.stderr[-4000:]).strip()
        return Outcome(block, "failed", f"exit code {proc.returncode}\n{tail}", dt)
    return Outcome(block, "passed", "", dt)


def collect(files: list[str] | None = None) -> tuple[list[Block], list[str]]:
    """Every checked block of the pages, and every marker and link error."""
    blocks, errors = [], []
    for page in pages(files):
        page_blocks = parse(page)
        blocks += page_blocks
        for b in page_blocks:
            errors += marker_errors(b)
        errors += link_errors(page)
    return blocks, errors


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Run the command blocks of docs/.")
    p.add_argument("files", nargs="*", help="pages to check (default: docs/**/*.md)")
    p.add_argument("--slow", action="store_true", help="also run the blocks marked slow")
    p.add_argument("--list", action="store_true", help="list the blocks and stop")
    args = p.parse_args(argv)
    blocks, errors = collect(args.files)
    for e in errors:
        print(f"ERROR {e}")
    if args.list:
        for b in blocks:
            flags = " ".join(f"{k}={v}" if v else k for k, v in b.options.items())
            print(f"{b.id:40s} {b.lang:7s} {b.marker or '-':9s} {flags}")
        return 1 if errors else 0
    counts = {"passed": 0, "failed": 0, "pending": 0, "skipped": 0, "shown": 0}
    for b in blocks:
        if not b.runnable:
            counts["shown"] += 1
            continue
        if b.slow and not args.slow:
            counts["skipped"] += 1
            print(f"skip     {b.id} (slow; --slow runs it)")
            continue
        o = run_block(b)
        counts[o.status] += 1
        print(f"{o.status:8s} {b.id} ({o.seconds:.1f} s){' ' + o.detail if o.detail else ''}")
    summary = ", ".join(f"{v} {k}" for k, v in counts.items())
    print(f"doccheck: {summary}; {len(errors)} marker/link errors")
    return 1 if errors or counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
