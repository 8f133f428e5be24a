#!/usr/bin/env bash
# The short GPU check (device machine, ~5 minutes): paper-profile training samples/s and inference ms/frame
# (targets: >= 1500 samples/s and <= 3 ms/frame on one H100), then a short paper-profile training of the full
# model on a small synthetic drive through the real CLI (AMP bf16, channels-last, loader workers).
#   bash bench/gpu_check.sh            # writes $OUT/gpu_check.log when $OUT is set
set -euo pipefail
cd "$(dirname "$0")/.."
LOG="${OUT:-/tmp}/gpu_check.log"
PY=${PY:-.venv/bin/python}
{
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
  $PY bench/bench_train.py --device cuda --profiles paper,lite --models topotraj,mtp --steps 20
  T=$(mktemp -d)
  $PY -m topotraj.cli.app synth --out "$T/rec" --length-m 800 --seed 1 --keyframes --name gpu
  $PY -m topotraj.cli.app ingest "$T"/rec/kitti/*/*_sync --map "$T/rec/clicks/gpu_hmi.csv" -o "$T/shards" --workers 8
  $PY -m topotraj.cli.app train --data "$T/shards" --out "$T/run" --config paper --epochs 5 --device cuda --set train.workers=6
  $PY -m topotraj.cli.app eval --model "$T/run" --data "$T/shards" --device cuda
} 2>&1 | tee "$LOG"
