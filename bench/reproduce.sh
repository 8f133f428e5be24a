#!/usr/bin/env bash
# The paper's tables on kitti-sim (and the rural benchmark): render, ingest, train every model, evaluate.
# Every step is resumable: rerun the script after a stop and it continues where it was (finished steps are
# skipped, an interrupted training continues with --resume). Long: hours on a 2-core CPU (see docs/results.md).
#
#   bench/reproduce.sh                 # everything, into reproduce/
#   OUT=/data/r EPOCHS=40 MODELS="topotraj mtp" bench/reproduce.sh
#   NICE=19 bench/reproduce.sh         # in the background, below other work
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-reproduce}
SHARED=${SHARED:-../shared/data}
EPOCHS=${EPOCHS:-40}
CONFIG=${CONFIG:-lite}
MODELS=${MODELS:-"topotraj mtp multipath covernet heatmap-only topotraj-t0 topotraj-t1 topotraj-t2 topotraj-t3"}
T="nice -n ${NICE:-0} .venv/bin/topotraj"
M=$SHARED/kitti-topometric
K=$OUT/kitti-sim
mkdir -p "$OUT"

step() { echo "== $(date -u +%FT%TZ) $*" | tee -a "$OUT/steps.log"; }

# 1. synthetic HDL-64E scans along the seven real KITTI drives (keyframes only)
if [ ! -f "$OUT/render.done" ]; then
  step "render kitti-sim"; $T synth kitti-sim --out "$K" --shared "$SHARED" && touch "$OUT/render.done"
fi

# 2. ingest: train 00/02/05/07, test 08/09/10 (the paper's split), each drive with its own clicked map
if [ ! -f "$OUT/ingest.done" ]; then
  step "ingest"
  $T ingest "$K"/2011_10_03/2011_10_03_drive_0027_sync "$K"/2011_10_03/2011_10_03_drive_0034_sync \
    "$K"/2011_09_30/2011_09_30_drive_0018_sync "$K"/2011_09_30/2011_09_30_drive_0027_sync \
    --map "$M"/kitti_00_hmi.csv --map "$M"/kitti_02_hmi.csv --map "$M"/kitti_05_hmi.csv --map "$M"/kitti_07_hmi.csv \
    -o "$OUT/train" --workers 2
  for s in 08:0028 09:0033 10:0034; do
    $T ingest "$K/2011_09_30/2011_09_30_drive_${s#*:}_sync" --map "$M/kitti_${s%%:*}_hmi.csv" -o "$OUT/test${s%%:*}" --workers 2
  done
  touch "$OUT/ingest.done"
fi

# 3. train every model (last.pt is evaluated: nothing is selected on the test drives)
for model in $MODELS; do
  run="$OUT/runs/$model"
  if [ -f "$run/done" ]; then continue; fi
  resume=""; [ -f "$run/checkpoints/last.pt" ] && resume="--resume"
  step "train $model ($CONFIG, $EPOCHS epochs) $resume"
  ( time $T train --data "$OUT/train" --out "$run" --model "$model" --config "$CONFIG" --epochs "$EPOCHS" --seed 0 $resume ) \
    2>&1 | tee -a "$OUT/train-$model.log" | grep -E "^epoch|^done|^real"
  touch "$run/done"
done

# 4. evaluate: Table A (every model and the baselines per test sequence), Table B (offsets 0-3 m, 3 repeats)
for seq in 08 09 10; do
  for metric in paper aligned; do
    step "eval KITTI-$seq ($metric)"
    args=()
    for model in $MODELS; do args+=(--model "$OUT/runs/$model/checkpoints/last.pt"); done
    $T eval "${args[@]}" --model const-vel --model route --data "$OUT/test$seq" --perturb 0,1,2,3 --repeats 3 \
      --metric "$metric" --report "$OUT/eval/kitti-$seq-$metric.json" \
      $([ "$metric" = paper ] && echo --pictures "$OUT/eval/pictures-$seq" --samples 8)
  done
done
step "done: reports in $OUT/eval/"
