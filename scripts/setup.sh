#!/usr/bin/env bash
# Create .venv (if absent) with everything sb3-icopro, its tests and its environments need.
# torch 2.13.0 goes in first: this machine holds its CPU wheel, and any other torch request pulls a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup.sh: creating .venv"
  "$PYTHON" -m venv .venv
fi

# pip quietly; on failure show its output and stop with its exit status and a one-line reason.
pip_install() {
  local log status
  log=$(mktemp)
  if .venv/bin/python -m pip install --quiet "$@" >"$log" 2>&1; then
    grep -v "^WARNING: Location" "$log" || true
    rm -f "$log"
  else
    status=$?
    cat "$log" >&2
    rm -f "$log"
    echo "setup.sh: 'pip install $*' failed (exit status $status); nothing after it was installed" >&2
    exit "$status"
  fi
}

pip_install --upgrade pip
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  echo "setup.sh: installing torch 2.13.0 (CPU)"
  pip_install torch==2.13.0
fi
TORCH_VERSION=$(.venv/bin/python -W ignore -c "import torch; print(torch.__version__.split('+')[0])")
# Keep whatever torch is installed: a constraint stops any dependency from upgrading it.
echo "torch==${TORCH_VERSION}" > .venv/torch-constraint.txt
echo "setup.sh: installing sb3-icopro and its extras (a few minutes on a fresh machine)"
pip_install -c .venv/torch-constraint.txt -e ".[envs,zoo,web,bench,cluster,tests,docs]"
# The web labeler's browser test drives Debian's Chromium through Playwright (Playwright downloads no browser).
# SETUP_SKIP_BROWSER=1 leaves it out (the browser test is then skipped).
if [ "${SETUP_SKIP_BROWSER:-0}" != 1 ] && ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "setup.sh: installing Debian's chromium for the browser test"
  (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) || echo "chromium could not be installed: the browser test will be skipped"
fi
.venv/bin/python -c "import sb3_icopro, torch; print(f'sb3-icopro {sb3_icopro.__version__} ready (torch {torch.__version__})')"
