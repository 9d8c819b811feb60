#!/usr/bin/env bash
# Set up navrl in ./.venv: a virtual environment with navrl and its dev tools installed.
# Safe to run again; it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch first, pinned: an unpinned install would pull a multi-GB CUDA build. Where pip finds
# no CPU wheel of its own (PyPI's Linux torch is the CUDA one), name PyTorch's CPU index:
# NAVRL_TORCH_INDEX=https://download.pytorch.org/whl/cpu bash scripts/setup.sh
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    .venv/bin/python -m pip install --quiet ${NAVRL_TORCH_INDEX:+--index-url "$NAVRL_TORCH_INDEX"} "torch==2.13.0"
fi
.venv/bin/python -m pip install --quiet -e ".[dev]"
echo "navrl $(.venv/bin/navrl --version) is set up in .venv"
