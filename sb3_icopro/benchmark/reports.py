"""What every benchmark result records: the commit of the code it ran, and its JSON report."""

from __future__ import annotations

import json
import pathlib
import subprocess
from typing import Any

from sb3_icopro.benchmark.paths import REPOSITORY

# What a run's results depend on: "-dirty" is added to the commit when any of these differs from it.
CODE_PATHS = ("sb3_icopro", "benchmarks/*.py", "zoo_configs", "setup.cfg", "pyproject.toml")


def commit_hash() -> str:
    """The short commit of HEAD, with ``-dirty`` when the code the results depend on has uncommitted changes."""
    try:
        repo = REPOSITORY
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True, cwd=repo)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS],
            capture_output=True,
            text=True,
            cwd=repo,
        )
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_report(report: dict[str, Any], out: pathlib.Path | None) -> None:
    """Print ``report`` as JSON, and write it to ``out`` when given (the benchmarks' JSON results)."""
    text = json.dumps(report, indent=2)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
