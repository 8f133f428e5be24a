#!/usr/bin/env bash
# The paper's tables on kitti-sim and a synthetic rural benchmark: render, ingest, train every model, evaluate,
# write the tables of docs/results.md. Every step is resumable: rerun the script after a stop and it continues
# where it was (finished steps are skipped, an interrupted training continues with --resume; the full model's
# offset, route-reliance and picture reports are redone only when its checkpoint is newer). Long: days of CPU
# on a 2-core machine for every model (see docs/results.md for what one session gets through).
#
#   bench/reproduce.sh                      # everything, into reproduce/
#   OUT=/data/r EPOCHS=40 MODELS="topotraj mtp" bench/reproduce.sh
#   NICE=19 bench/reproduce.sh              # in the background, below other work
#   ONLY=eval bench/reproduce.sh            # evaluate the checkpoints there are now (also runs in progress) and
#                                           # write the tables; no training
#   ONLY=train MODELS="cnn mtp" bench/reproduce.sh   # train these and stop (then ONLY=eval for every model)
#   RURAL=0 bench/reproduce.sh              # kitti-sim only
#   TRAIN_ARGS="--set train.threads=1" …    # extra `topotraj train` arguments (two runs side by side, one core each)
#
# bash reads a script while it runs it: to edit this file during a run, run a copy of it instead,
#   cp bench/reproduce.sh /tmp/r.sh && REPO=$PWD bash /tmp/r.sh
# `cnn` is the plain CNN regressor every learned model is measured against: MTP with one mode.
set -euo pipefail
cd "${REPO:-$(dirname "$0")/..}"
OUT=${OUT:-reproduce}
SHARED=${SHARED:-../shared/data}
EPOCHS=${EPOCHS:-40}
CONFIG=${CONFIG:-lite}
MODELS=${MODELS:-"topotraj cnn mtp multipath covernet heatmap-only topotraj-t0 topotraj-t1 topotraj-t2 topotraj-t3"}
RURAL_MODELS=${RURAL_MODELS:-"topotraj cnn mtp multipath covernet"}
ONLY=${ONLY:-all}
TRAIN_ARGS=${TRAIN_ARGS:-}
RURAL=${RURAL:-1}
T="nice -n ${NICE:-0} .venv/bin/topotraj"
M=$SHARED/kitti-topometric
K=$OUT/kitti-sim
mkdir -p "$OUT/eval"

step() { echo "== $(date -u +%FT%TZ) $*" | tee -a "$OUT/steps.log"; }

# train MODEL DATA RUN: one model, resumable; a finished run has RUN/done
train() {
  local model=$1 data=$2 run=$3 resume="" zoo=("--model" "$1")
  if [ -f "$run/done" ]; then return; fi
  [ -f "$run/checkpoints/last.pt" ] && resume="--resume"
  [ "$model" = cnn ] && zoo=(--model mtp --set model.modes=1)
  step "train $model on $data ($CONFIG, $EPOCHS epochs) $resume"
  ( time $T train --data "$data" --out "$run" "${zoo[@]}" --config "$CONFIG" --epochs "$EPOCHS" --seed 0 $resume $TRAIN_ARGS ) \
    2>&1 | tee -a "$OUT/train-$(echo "${run#"$OUT"/}" | tr / -).log" | grep -E "^epoch|^done|^real"
  touch "$run/done"
}

# models RUNS: --model arguments for every run folder that has a checkpoint (finished or not)
models() {
  local runs=$1 args=()
  for model in $MODELS; do
    [ -f "$runs/$model/checkpoints/last.pt" ] && args+=(--model "$runs/$model/checkpoints/last.pt")
  done
  echo "${args[@]}"
}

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
if [ "$ONLY" != eval ]; then
  for model in $MODELS; do train "$model" "$OUT/train" "$OUT/runs/$model"; done
fi

# 4. evaluate on KITTI-08/09/10. Tables A and C: every model and both baselines at route offset 0, both metric
#    variants. Table B: the full model at offsets 0-3 m, 3 repeats (with the offset plot), and at 0-20 m split into
#    straight and turning samples (bench/route_reliance.py). Pictures: the full model and the baselines on the worst
#    and on random samples of each sequence.
evaluate() { [ "$ONLY" != train ]; }
# fresh REPORT: it exists and is newer than the full model's checkpoint (the full-model-only reports are kept)
fresh() { [ -f "$1" ] && [ "$1" -nt "$full" ]; }
args=$(models "$OUT/runs")
full="$OUT/runs/topotraj/checkpoints/last.pt"
for seq in 08 09 10; do
  evaluate || break
  for metric in paper aligned; do
    step "eval KITTI-$seq ($metric)"
    # shellcheck disable=SC2086  # one word per argument
    $T eval $args --model const-vel --model route --data "$OUT/test$seq" --perturb 0 --metric "$metric" \
      --report "$OUT/eval/kitti-$seq-$metric.json"
  done
  # every model on straight and on turning samples (ground truth ending > 4 m to the side)
  .venv/bin/python bench/route_reliance.py --csv "$OUT/eval/kitti-$seq-paper.csv" --data "$OUT/test$seq" \
    > "$OUT/eval/turns-$seq.md"
  [ -f "$full" ] || continue
  if ! fresh "$OUT/eval/kitti-$seq-offsets.json"; then
    step "eval KITTI-$seq (route offsets 0-3 m)"
    $T eval --model "$full" --model const-vel --model route --data "$OUT/test$seq" --perturb 0,1,2,3 --repeats 3 \
      --report "$OUT/eval/kitti-$seq-offsets.json"
  fi
  if ! fresh "$OUT/eval/route-reliance-$seq.md"; then
    step "eval KITTI-$seq (route offsets 0-20 m: what the model takes from the route, straight vs turning)"
    $T eval --model "$full" --model route --data "$OUT/test$seq" --perturb 0,5,10,20 --repeats 3 \
      --report "$OUT/eval/kitti-$seq-far.json" > /dev/null
    .venv/bin/python bench/route_reliance.py --csv "$OUT/eval/kitti-$seq-far.csv" --data "$OUT/test$seq" \
      | tee "$OUT/eval/route-reliance-$seq.md"
  fi
  for select in worst random; do
    fresh "$OUT/eval/pictures-$seq-$select.json" && continue
    $T eval --model "$full" --model const-vel --model route --data "$OUT/test$seq" --perturb 0 \
      --pictures "$OUT/eval/pictures-$seq-$select" --samples 6 --select "$select" --report "$OUT/eval/pictures-$seq-$select.json"
  done
done

# 5. rural: Pandar64 on unpaved tracks, training and test regions from different seeds (another world each)
if [ "$RURAL" = 1 ]; then
  R=$OUT/rural
  if [ ! -f "$R/render.done" ]; then
    step "render rural"
    $T synth --env rural --keyframes --seed 11 --length-m 6000 --out "$R/train-src" --name rural-train
    $T synth --env rural --keyframes --seed 12 --length-m 2000 --out "$R/test-src" --name rural-test
    touch "$R/render.done"
  fi
  if [ ! -f "$R/ingest.done" ]; then
    step "ingest rural"
    for part in train test; do
      $T ingest "$R/$part-src"/kitti/*/*_sync --map "$R/$part-src/clicks/rural-${part}_hmi.csv" -o "$R/$part"
    done
    touch "$R/ingest.done"
  fi
  if [ "$ONLY" != eval ]; then
    for model in $RURAL_MODELS; do train "$model" "$R/train" "$R/runs/$model"; done
  fi
  rargs=$(MODELS=$RURAL_MODELS models "$R/runs")
  for metric in paper aligned; do
    evaluate || break
    step "eval rural ($metric)"
    # shellcheck disable=SC2086
    $T eval $rargs --model const-vel --model route --data "$R/test" --perturb 0 --metric "$metric" \
      --report "$OUT/eval/rural-$metric.json"
  done
fi

# 6. the tables of docs/results.md
evaluate || exit 0
.venv/bin/python bench/results.py --out "$OUT" --doc docs/results.md
step "done: reports in $OUT/eval/, tables in docs/results.md"
