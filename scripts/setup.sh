#!/usr/bin/env bash
# Create .venv (if absent) with everything sb3-icopro, its tests and its environments need.
# torch 2.13.0 goes in first: this machine holds its CPU wheel, and any other torch request pulls a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
PIP=".venv/bin/python -m pip"
$PIP install --quiet --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  $PIP install --quiet torch==2.13.0 2>&1 | grep -v "^WARNING: Location" || true
fi
TORCH_VERSION=$(.venv/bin/python -c "import torch; print(torch.__version__.split('+')[0])" 2>/dev/null)
# Keep whatever torch is installed: a constraint stops any dependency from upgrading it.
echo "torch==${TORCH_VERSION}" > .venv/torch-constraint.txt
$PIP install --quiet -c .venv/torch-constraint.txt -e ".[envs,zoo,web,bench,tests,docs]" 2>&1 | grep -v "^WARNING: Location" || true
# The web labeler's browser test drives Debian's Chromium through Playwright (Playwright downloads no browser).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) || echo "chromium could not be installed: the browser test will be skipped"
fi
.venv/bin/python -c "import sb3_icopro, torch; print(f'sb3-icopro {sb3_icopro.__version__} ready (torch {torch.__version__})')"
