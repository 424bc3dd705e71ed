#!/usr/bin/env bash
# The roofline of one training step on a machine with an NVIDIA GPU (CUDA 12 driver), from a clone:
#   bash benchmarks/gpu_roofline.sh
# Installs mdann with the CUDA plugin of the pinned jax into .venv-gpu, checks that JAX sees the GPU,
# and runs benchmarks/roofline.py there (CLNN and MDANN on both systems, ~5 minutes), appending its
# table to benchmarks/RESULTS.md.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv-gpu
.venv-gpu/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[cuda]'
.venv-gpu/bin/python -c "import jax; d = jax.devices(); print(d); assert d[0].platform == 'gpu', 'JAX does not see a GPU'"
.venv-gpu/bin/python benchmarks/roofline.py --models clnn mdann --repeats 5 "$@"
