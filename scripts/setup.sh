#!/usr/bin/env bash
# Create .venv and install the package with its test, bench, ray and docs extras (ray: the sweep's Ray
# launcher, tested for real in tests/test_sweep.py; plain ray core, ~250 MB, ~15 s to install; docs:
# Sphinx, its theme and MyST, to build the manual under docs/).
# torch is installed first from the CPU wheel (pip install torch==2.13.0); a bare `torch`
# requirement on a machine without torch would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[test,bench,ray,docs]"
echo "setup done: $(.venv/bin/python -c 'import torch, torchrl; print("torch", torch.__version__, "torchrl", torchrl.__version__)')"
