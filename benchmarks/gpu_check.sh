#!/usr/bin/env bash
# The GPU figures of issue 13 in one short run (< 5 minutes on an H100-class machine):
#   1. one SWA update (torch path on CUDA) for 20,000 and 1,000,000 particles, with the
#      gather floor and a full filter step        (benchmarks/swa_update.py --device cuda)
#   2. a 400-frame route localised with 20,000 particles, frames/s (benchmarks/route_speed.py)
# Needs a Python with mafs installed and a CUDA build of torch: PYTHON=... bash benchmarks/gpu_check.sh
# Results: benchmarks/results/swa_update_cuda.json, swa_update_cuda_1000000.json, route_speed_cuda.json (and stdout).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
"$python" -c "import torch, sys; ok = torch.cuda.is_available(); print('cuda:', torch.cuda.get_device_name(0) if ok else 'none'); sys.exit(0 if ok else 3)"
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv || true
start=$(date +%s)
timeout 120 "$python" benchmarks/swa_update.py --device cuda --particles 20000 --repeats 25 --reference-particles 0
timeout 150 "$python" benchmarks/swa_update.py --device cuda --particles 1000000 --repeats 15 --reference-particles 0
timeout 240 "$python" benchmarks/route_speed.py --device cuda --frames 400 --particles 20000
echo "gpu_check: done in $(( $(date +%s) - start )) s"
