"""scripts/setup.sh stops with pip's exit status and says why when pip fails (CI runs it: a hidden failure would
test an old environment)."""

from __future__ import annotations

import pathlib
import shutil
import stat
import subprocess

ROOT = pathlib.Path(__file__).resolve().parent.parent

FAKE_PYTHON = """#!/usr/bin/env bash
# A .venv python whose pip cannot install anything; everything else pretends to work.
if [ "$1" = "-m" ] && [ "$2" = "pip" ]; then
  echo "ERROR: Could not find a version that satisfies the requirement (fake)" >&2
  exit 3
fi
case "$*" in
  *"torch.__version__.split"*) echo 2.13.0 ;;
  *"ready"*) echo "sb3-icopro 0.1.0 ready (torch 2.13.0)" ;;
esac
exit 0
"""


def test_a_pip_failure_stops_the_script_with_its_status_and_a_reason(tmp_path):
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    python = tmp_path / ".venv" / "bin" / "python"
    python.parent.mkdir(parents=True)
    python.write_text(FAKE_PYTHON)
    python.chmod(python.stat().st_mode | stat.S_IEXEC)
    result = subprocess.run(["bash", "scripts/setup.sh"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stdout + result.stderr
    assert "Could not find a version" in result.stderr
    assert "setup.sh: 'pip install --upgrade pip' failed (exit status 3)" in result.stderr
    assert "ready" not in result.stdout
