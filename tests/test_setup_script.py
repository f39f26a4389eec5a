"""scripts/setup.sh stops with pip's exit status and says why when pip fails (CI runs it: a hidden failure would
test an old environment)."""

from __future__ import annotations

import pathlib
import shutil
import stat
import subprocess

ROOT = pathlib.Path(__file__).resolve().parent.parent

FAKE_PYTHON = """#!/usr/bin/env bash
# A .venv python whose pip fails (PIP_STATUS, default 3) or succeeds; everything else pretends to work.
if [ "$1" = "-m" ] && [ "$2" = "pip" ]; then
  if [ "${PIP_STATUS:-3}" != 0 ]; then
    echo "ERROR: Could not find a version that satisfies the requirement (fake)" >&2
    exit "${PIP_STATUS:-3}"
  fi
  exit 0
fi
case "$*" in
  *"torch.__version__.split"*) echo 2.13.0 ;;
  *"ready"*) echo "sb3-icopro 0.1.0 ready (torch 2.13.0)" ;;
esac
exit 0
"""


def run_setup(tmp_path: pathlib.Path, pip_status: int) -> subprocess.CompletedProcess[str]:
    """setup.sh in a copy of the repository whose .venv python is :data:`FAKE_PYTHON`."""
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    python = tmp_path / ".venv" / "bin" / "python"
    python.parent.mkdir(parents=True)
    python.write_text(FAKE_PYTHON)
    python.chmod(python.stat().st_mode | stat.S_IEXEC)
    env = {"PATH": "/usr/bin:/bin", "PIP_STATUS": str(pip_status), "SETUP_SKIP_BROWSER": "1"}
    return subprocess.run(["bash", "scripts/setup.sh"], cwd=tmp_path, capture_output=True, text=True, timeout=60, env=env)


def test_a_pip_failure_stops_the_script_with_its_status_and_a_reason(tmp_path):
    result = run_setup(tmp_path, pip_status=3)
    assert result.returncode == 3, result.stdout + result.stderr
    assert "Could not find a version" in result.stderr
    assert "setup.sh: 'pip install --upgrade pip' failed (exit status 3)" in result.stderr
    assert "ready" not in result.stdout


def test_the_script_says_what_it_is_doing(tmp_path):
    """A fresh set-up takes minutes: each step says so before it starts, and the last line says it is ready."""
    result = run_setup(tmp_path, pip_status=0)
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert "setup.sh: installing sb3-icopro and its extras (a few minutes on a fresh machine)" in lines
    assert lines[-1] == "sb3-icopro 0.1.0 ready (torch 2.13.0)"
