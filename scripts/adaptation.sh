#!/usr/bin/env bash
# S2 online adaptation (docs/results/adaptation.md): the shipped S1 network fine-tuned with
# SSL-NBV on each fold's two training peppers; each snapshot, the start network and the
# baselines scored on the same 50 cycles of the fold's test pepper; the fine-tuned networks
# scored on S1 fold 1's tomatoes (forgetting). Resumable by stage: rerun after a stop; a
# finished stage is skipped, a stopped training continues from its last checkpoint, a
# stopped evaluation from its journal.
#   scripts/adaptation.sh train FOLD [T]        fine-tune, a snapshot every 1,000 motions
#   scripts/adaptation.sh eval FOLD K [K ...]   score snapshots K (and the references)
#   scripts/adaptation.sh forget FOLD K         snapshot K on S1 fold 1 beside its start
#   scripts/adaptation.sh mix FOLD T            the remedy for forgetting: fine-tune on the
#       fold's two training peppers and two of S1 fold 1's training tomatoes (T1, T6: half
#       the cycles on the old crop), then score it on both crops
#   scripts/adaptation.sh early FOLD            minutes to adapt: 500 motions, snapshots at
#       250 and 500 (the train stage's first 500, kept), each scored as eval does
#   scripts/adaptation.sh rw FOLD T             RW: the shipped network fine-tuned on the
#       fold's two training plants of a collected RW dataset (snapshots every 500), then
#       it, its start and the baselines scored on 50 cycles of the fold's test plant
#   scripts/adaptation.sh variants FOLD         no more motions: SWA of the fold's snapshots
#       1,000-3,000, and 11 votes (with the start network's 11 votes beside them)
#   scripts/adaptation.sh all FOLD [T]          train, eval and forget, in order
# OUT (default runs/adapt) holds the runs, SSLNBV is the command (default .venv/bin/sslnbv),
# WORKERS the evaluation processes (default 0: all cores).
set -euo pipefail
OUT=${OUT:-runs/adapt}; SSLNBV=${SSLNBV:-.venv/bin/sslnbv}
stage=$1; fold=$2; shift 2
run=$OUT/train/s2-fold$fold-log_count

train() {  # T
  local T=$1 resume=()
  [ -f "$run/checkpoint-$T.pt" ] && return
  [ -f "$run/checkpoint.pt" ] && resume=(--resume)
  $SSLNBV train --method sslnbv --scenario s2 --fold "$fold" --preset fast --iterations "$T" \
    --init s1-fold1 --label log_count --seed 0 \
    --set "snapshot_at=$( (seq 1000 1000 "$T"; echo "$T") | sort -nu | paste -sd,)" \
    "${resume[@]}" --out "$run"
}

score() {  # planner name, on scenario $2, fold $3, into $4, options
  $SSLNBV evaluate --scenario "$2" --folds "$3" --reps 50 --seed 0 --planner "$1" \
    --workers "${WORKERS:-0}" --out "$4" "${@:5}"
}

evaluate() {  # K ...
  local o=$OUT/eval/s2-fold$fold k
  score sslnbv@s1-fold1 s2 "$fold" "$o/start"
  score predefined s2 "$fold" "$o/predefined"
  score random s2 "$fold" "$o/random"
  score pcnbv@s1-fold1-pcnbv s2 "$fold" "$o/pcnbv"  # S1's PC-NBV: dense labels, no S2 ones
  for k in "$@"; do score "sslnbv@$run/checkpoint-$k.pt" s2 "$fold" "$o/ft-$k"; done
}

forget() {  # K: S1 fold 1's test tomatoes (T3, T8), never seen by the start network
  score sslnbv@s1-fold1 s1 1 "$OUT/eval/s1-fold1/start"
  score "sslnbv@$run/checkpoint-$1.pt" s1 1 "$OUT/eval/s1-fold1/ft-s2-fold$fold-$1"
}

mix() {  # T [TOMATOES]: T1,T6 by default (half the cycles); more, a larger old-crop share
  local T=$1 tomatoes=${2:-T1,T6} d peppers resume=() tag=""
  [ "$tomatoes" = T1,T6 ] || tag=-${tomatoes//,/}
  d=$OUT/train/s2-fold$fold-log_count-mix$tag
  peppers=$(printf 'P%s,' 1 2 3 | sed "s/P$fold,//; s/,$//")
  if [ ! -f "$d/checkpoint-$T.pt" ]; then
    [ -f "$d/checkpoint.pt" ] && resume=(--resume)
    $SSLNBV train --method sslnbv --scenario s2 --plants "$peppers,$tomatoes" --preset fast \
      --iterations "$T" --init s1-fold1 --label log_count --seed 0 "${resume[@]}" --out "$d"
  fi
  score "sslnbv@$d/checkpoint.pt" s2 "$fold" "$OUT/eval/s2-fold$fold/mix$tag-$T"
  score "sslnbv@$d/checkpoint.pt" s1 1 "$OUT/eval/s1-fold1/mix$tag-s2-fold$fold-$T"
}

variants() {  # what costs no more motions: SWA of the snapshots, and 11 votes
  local o=$OUT/eval/s2-fold$fold ks=()
  for k in 1000 2000 3000; do [ -f "$run/checkpoint-$k.pt" ] && ks+=("$run/checkpoint-$k.pt"); done
  [ -f "$run/checkpoint-swa.pt" ] || $SSLNBV average "${ks[@]}" --out "$run/checkpoint-swa.pt"
  score "sslnbv@$run/checkpoint-swa.pt" s2 "$fold" "$o/ft-swa"
  score "sslnbv@$run/checkpoint-1000.pt" s2 "$fold" "$o/ft-1000-v11" --votes 11
  score sslnbv@s1-fold1 s2 "$fold" "$o/start-v11" --votes 11
}

rw() {  # T
  local T=$1 data=$OUT/rw-dataset d=$OUT/train/rw-fold$fold-log_count o=$OUT/eval/rw-fold$fold
  local resume=() k
  [ -f "$data/views.json" ] || $SSLNBV collect --scenario rw --plants RT1,RT2,RT3 --poses 4 \
    --seed 0 --out "$data"
  if [ ! -f "$d/checkpoint-$T.pt" ]; then
    [ -f "$d/checkpoint.pt" ] && resume=(--resume)
    $SSLNBV train --method sslnbv --scenario rw --fold "$fold" --dataset "$data" --preset fast \
      --iterations "$T" --init s1-fold1 --label log_count --seed 0 \
      --set "snapshot_at=$(seq -s, 500 500 "$T")" "${resume[@]}" --out "$d"
  fi
  for k in start predefined random $(seq 500 500 "$T"); do
    [ -f "$o/$k/summary.json" ] && continue
    case $k in
      start) p=sslnbv@s1-fold1 ;; predefined|random) p=$k ;; *) p=sslnbv@$d/checkpoint-$k.pt ;;
    esac
    $SSLNBV evaluate --scenario rw --folds "$fold" --dataset "$data" --reps 50 --seed 0 \
      --planner "$p" --workers "${WORKERS:-0}" --out "$o/$k"
  done
}

case $stage in
  train) train "${1:-3000}" ;;
  eval) evaluate "$@" ;;
  forget) forget "$1" ;;
  mix) mix "$@" ;;
  early) early ;;
  rw) rw "$1" ;;
  variants) variants ;;
  all) T=${1:-3000}; train "$T"; evaluate $(seq 1000 1000 "$T"); forget "$T" ;;
  *) echo "usage: $0 train|eval|forget|mix|early|rw|variants|all FOLD ..." >&2; exit 2 ;;
esac
