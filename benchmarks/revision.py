"""Planner modules of a former git revision, importable beside the current ones, so that a
benchmark measures before and after in one process (``--against REV``)."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def planner_modules_at(
    rev: str, modules: tuple[str, ...], prefix: str, missing_ok: bool = False
) -> str:
    """Write ``primal2/planners/{name}.py`` of git revision ``rev``, for every name of
    ``modules``, into one package whose imports of each other point inside it (the planner
    registration is left out), put it on ``sys.path`` and return the package's name.

    The package is named by ``prefix`` and the sources' hash, in a fixed temporary folder, and an
    unchanged file is not rewritten, so numba's disk cache serves later runs of one revision.

    Raises:
        SystemExit: ``git show`` failed for a module, unless ``missing_ok`` (then the module is
            left out: one the revision does not have).
    """
    sources = {}
    for name in modules:
        show = subprocess.run(
            ["git", "show", f"{rev}:primal2/planners/{name}.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        if show.returncode != 0:
            if missing_ok:
                continue
            raise SystemExit(f"--against {rev}: git show failed: {show.stderr.strip()}")
        sources[name] = show.stdout
    digest = hashlib.sha1("".join(n + s for n, s in sources.items()).encode()).hexdigest()[:12]
    pkg = f"{prefix}_at_{digest}"
    root = Path(tempfile.gettempdir()) / f"bench_{prefix}"
    (root / pkg).mkdir(parents=True, exist_ok=True)
    (root / pkg / "__init__.py").touch()
    for name, src in sources.items():
        for other in sources:
            src = src.replace(f"primal2.planners.{other}", f"{pkg}.{other}")
            src = src.replace(f"from primal2.planners import {other}", f"from {pkg} import {other}")
        src = re.sub(r"^@register_planner\(.*\)$", "", src, flags=re.M)
        path = root / pkg / f"{name}.py"
        # Rewriting an unchanged file would give it a new mtime, which voids numba's cache.
        if not path.exists() or path.read_text() != src:
            path.write_text(src)
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return pkg
