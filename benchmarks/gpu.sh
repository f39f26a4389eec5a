#!/usr/bin/env bash
# ICoPro on Pong and DQN on the proxy beside it, for about 8 minutes at the paper's sizes, on a CUDA machine:
#   bash benchmarks/gpu.sh                       # sets up .venv (scripts/setup.sh), then benchmarks/gpu.py
#   GPU_BUDGET_SECONDS=60 bash benchmarks/gpu.sh # another budget, in seconds of training per run
# Results go to benchmarks/results/gpu_pong.json (GPU_OUT elsewhere); arguments after the command go to gpu.py
# (e.g. --set steps_per_iteration=100 for a smoke run). GPU_SKIP_SETUP=1 skips the set-up; PYTHON picks the
# interpreter (default .venv/bin/python).
# scripts/setup.sh keeps a torch that is installed; without one it installs torch 2.13.0 from PyPI, whose Linux
# x86_64 wheel is built for CUDA. The script says below whether CUDA was found; without it the runs use the CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${GPU_SKIP_SETUP:-0}" != 1 ]; then
  bash scripts/setup.sh
fi
PYTHON=${PYTHON:-.venv/bin/python}
"$PYTHON" -c "import torch; print(f'torch {torch.__version__}, CUDA available: {torch.cuda.is_available()}')"
command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi --query-gpu=name,memory.total --format=csv || true
exec "$PYTHON" benchmarks/gpu.py --budget-seconds "${GPU_BUDGET_SECONDS:-480}" \
  --out "${GPU_OUT:-benchmarks/results/gpu_pong.json}" "$@"
