#!/usr/bin/env bash
# Table D of docs/results.md, first runs: a model with and without motion history on the kitti-sim stores that
# bench/reproduce.sh ingests (OUT/train, OUT/test08|09|10), trained side by side (one torch thread each), then
# evaluated at route offset 0 on KITTI-08/09/10 with the straight | turning split and timed (bench_history.py).
# Resumable like reproduce.sh: a finished run has RUN/done, an interrupted one continues with --resume, an
# evaluation whose report is newer than the checkpoint is skipped.
#
#   OUT=/work/repro EPOCHS=6 NICE=19 nohup bench/table_d.sh > table_d.log 2>&1 &
#   ONLY=eval OUT=/work/repro bench/table_d.sh        # evaluate what there is now
#
# VARIANTS: "NAME:MODEL:SETTINGS" (settings comma-separated --set values); the default is the full model without
# and with history (the past channel + the BEVs of the 2 previous keyframes).
set -euo pipefail
cd "${REPO:-$(dirname "$0")/..}"
OUT=${OUT:-reproduce}
EPOCHS=${EPOCHS:-6}
CONFIG=${CONFIG:-lite}
ONLY=${ONLY:-all}
RUNS=${RUNS:-$OUT/runs-d}
EVAL=${EVAL:-$OUT/eval-d}
VARIANTS=${VARIANTS:-"topotraj:topotraj: topotraj-history:topotraj:model.past_channel=true,model.history_frames=2"}
T="nice -n ${NICE:-0} .venv/bin/topotraj"
mkdir -p "$RUNS" "$EVAL"

step() { echo "== $(date -u +%FT%TZ) $*" | tee -a "$OUT/steps-d.log"; }

# train NAME MODEL SETTINGS: one run, resumable, one torch thread
train() {
  local name=$1 model=$2 settings=$3 run="$RUNS/$1" resume="" sets=(--set train.threads=1)
  [ -f "$run/done" ] && return
  [ -f "$run/checkpoints/last.pt" ] && resume="--resume"
  IFS=, read -ra extra <<< "$settings"
  for s in "${extra[@]}"; do sets+=(--set "$s"); done
  step "train $name ($model ${settings:-no extra settings}, $CONFIG, $EPOCHS epochs) $resume"
  ( time $T train --data "$OUT/train" --out "$run" --model "$model" --config "$CONFIG" --epochs "$EPOCHS" --seed 0 \
      "${sets[@]}" $resume ) > "$OUT/train-d-$name.log" 2>&1
  touch "$run/done"
}

if [ "$ONLY" != eval ]; then
  for v in $VARIANTS; do
    IFS=: read -r name model settings <<< "$v"
    train "$name" "$model" "$settings" &
  done
  wait
fi

args=()
for v in $VARIANTS; do
  name=${v%%:*}
  [ -f "$RUNS/$name/checkpoints/last.pt" ] && args+=(--model "$RUNS/$name/checkpoints/last.pt")
done
[ ${#args[@]} -gt 0 ] || { echo "no checkpoints in $RUNS yet"; exit 0; }
newest=$(ls -t "$RUNS"/*/checkpoints/last.pt | head -1)
for seq in 08 09 10; do
  report="$EVAL/kitti-$seq-paper.json"
  if [ ! -f "$report" ] || [ "$newest" -nt "$report" ]; then
    step "eval KITTI-$seq (Table D)"
    $T eval "${args[@]}" --model const-vel --model route --data "$OUT/test$seq" --perturb 0 --metric paper \
      --report "$report" > "$EVAL/kitti-$seq-paper.txt"
  fi
  .venv/bin/python bench/route_reliance.py --csv "$EVAL/kitti-$seq-paper.csv" --data "$OUT/test$seq" > "$EVAL/turns-$seq.md"
done
step "inference ms/frame (KITTI-09, batch 1, one thread)"
nice -n "${NICE:-0}" .venv/bin/python bench/bench_history.py --data "$OUT/test09" "${args[@]}" | tee "$EVAL/inference.txt"
step "table D done"
