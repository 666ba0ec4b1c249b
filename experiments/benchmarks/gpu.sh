#!/usr/bin/env bash
# The prepared command for a lent accelerator: one JSON line (experiments/benchmarks/gpu.py).
#   bash experiments/benchmarks/gpu.sh            # the full run (the card's numbers)
#   bash experiments/benchmarks/gpu.sh --dry-run  # toy sizes on any backend, CPU included (CI)
# PYTHON names the interpreter (default: the repository's .venv, else python3); the JAX it
# imports decides the backend (a CUDA build of jaxlib for a GPU).
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -z "${PYTHON:-}" ]; then
  if [ -x .venv/bin/python ]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
exec "$PYTHON" experiments/benchmarks/gpu.py "$@"
