#!/usr/bin/env bash
# Fruit-targeted SSL-NBV (docs/results/semantic.md): the shipped S1 network fine-tuned online
# with the roi label of SSL-Semantic-NBV on a fold's training plants, its segmenter the
# simulator's organ labels with NOISE label noise; every snapshot and the baselines scored
# on the same 50 cycles of the fold's fruit-bearing test plant. Resumable by stage: rerun
# after a stop; a stopped training continues from its last checkpoint, a stopped evaluation
# from its journal.
#   scripts/semantic.sh train FOLD NOISE [T]            fine-tune (snapshots 500 ... T)
#   scripts/semantic.sh eval FOLD PLANT NOISE K [K ...] score snapshots K, on PLANT
#   scripts/semantic.sh baselines FOLD PLANT            the references, on PLANT
#   scripts/semantic.sh reach FOLD PLANT                the organ's R after every candidate
#                                                       view (10 of the cycles, 33 views)
# OUT (default runs/fruit) holds the runs, SSLNBV is the command (default .venv/bin/sslnbv),
# WORKERS the evaluation processes (default 0: all cores), LABEL the label (default roi;
# roi_scaled: the same ranking on log_count's scale), CHANNELS the organs whose segmenter
# labels the network reads beside x, y, z (default none: PC-NBV's input; fruit: one 0/1
# channel a point, the shipped xyz network widened with zero weights; names end -chfruit).
set -euo pipefail
OUT=${OUT:-runs/fruit}; SSLNBV=${SSLNBV:-.venv/bin/sslnbv}
stage=$1; fold=$2; shift 2
LABEL=${LABEL:-roi}; CHANNELS=${CHANNELS:-}
channels=()
if [ -n "$CHANNELS" ]; then channels=(--input-organs "$CHANNELS"); fi
name() { echo "$LABEL-noise$1${CHANNELS:+-ch${CHANNELS//,/-}}"; }  # NOISE
run() { echo "$OUT/train/s1-fold$fold-$(name "$1")"; }

train() {  # NOISE T
  local d resume=() T=${2:-5000}
  d=$(run "$1")
  [ -f "$d/checkpoint-$T.pt" ] && return
  [ -f "$d/checkpoint.pt" ] && resume=(--resume)
  $SSLNBV train --scenario s1 --fold "$fold" --preset fast --init "s1-fold$fold" --label "$LABEL" \
    --target fruit --label-noise "$1" "${channels[@]}" --iterations "$T" --seed 0 \
    --set "snapshot_at=500,1000,1500,2000,$(seq -s, 3000 1000 "$T")" "${resume[@]}" --out "$d"
}

score() {  # PLANT OUT-NAME PLANNER-OPTIONS...
  local plant=$1 name=$2; shift 2
  $SSLNBV evaluate --scenario s1 --plants "$plant" --reps 50 --seed 0 --target fruit \
    --workers "${WORKERS:-0}" "$@" --out "$OUT/eval/s1-fold$fold-$plant/$name"
}

case $stage in
  train) train "$@" ;;
  eval) plant=$1 noise=$2; shift 2
        for k in "$@"; do
          score "$plant" "$(name "$noise")-$k" --planner "sslnbv@$(run "$noise")/checkpoint-$k.pt"
        done ;;
  baselines) plant=$1
        score "$plant" plant-trained --planner "sslnbv@s1-fold$fold"
        score "$plant" ig-oracle-roi --planner ig-oracle --label roi
        for p in predefined random voxel; do score "$plant" "$p" --planner "$p"; done ;;
  reach) plant=$1  # what any planner can reach: every candidate, in the fixed order
        $SSLNBV evaluate --scenario s1 --plants "$plant" --reps 10 --seed 0 --target fruit \
          --views 33 --workers "${WORKERS:-0}" --planner predefined \
          --out "$OUT/eval/s1-fold$fold-$plant/predefined-33views" ;;
  *) echo "usage: $0 train|eval|baselines|reach FOLD ..." >&2; exit 2 ;;
esac
