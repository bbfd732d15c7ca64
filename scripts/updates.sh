#!/usr/bin/env bash
# The two-updates-per-motion `fast` networks (docs/results/labels.md, "Two updates per robot
# motion"), trained again to ship them as s1-fold1 ... s1-fold5 (issue 33). Resumable by
# stage: rerun after a stop; a finished stage is skipped, a stopped training continues from
# its last checkpoint (one every 500 motions), a stopped evaluation from its journal.
#   scripts/updates.sh train FOLD [FOLD ...]   T = 5,000, log_count, 2 updates, SWA 3-5,000
#   scripts/updates.sh eval FOLD [FOLD ...]    the SWA network and the shipped one, 11 votes,
#       and Voxel-NBV and Pre-defined, on the fold's same 50 test cycles
# OUT (default runs/upd) holds the runs, SSLNBV is the command (default .venv/bin/sslnbv),
# WORKERS the evaluation processes (default 0: all cores).
set -euo pipefail
OUT=${OUT:-runs/upd}; SSLNBV=${SSLNBV:-.venv/bin/sslnbv}
stage=$1; shift

train() {  # FOLD
  local d=$OUT/train/fold$1 resume=()
  [ -f "$d/checkpoint-swa.pt" ] && return
  if [ ! -f "$d/checkpoint-5000.pt" ]; then
    [ -f "$d/checkpoint.pt" ] && resume=(--resume)
    $SSLNBV train --method sslnbv --scenario s1 --fold "$1" --preset fast --iterations 5000 \
      --label log_count --seed 0 --set snapshot_at=3000,4000,5000 --set checkpoint_every=500 \
      --set updates_per_iteration=2 "${resume[@]}" --out "$d"
  fi
  $SSLNBV average "$d"/checkpoint-{3000,4000,5000}.pt --out "$d/checkpoint-swa.pt"
}

score() {  # planner, fold, out, options
  [ -f "$3/summary.json" ] && return
  $SSLNBV evaluate --scenario s1 --folds "$2" --reps 50 --seed 0 --planner "$1" \
    --workers "${WORKERS:-0}" --out "$3" "${@:4}"
}

evaluate() {  # FOLD
  local o=$OUT/eval
  score "sslnbv@$OUT/train/fold$1/checkpoint-swa.pt" "$1" "$o/f$1-swa-v11" --votes 11
  score sslnbv@s1-fold$1 "$1" "$o/f$1-ship-v11" --votes 11
  score voxel "$1" "$o/f$1-voxel"
  score predefined "$1" "$o/f$1-predefined"
}

for fold in "$@"; do
  case $stage in
    train) train "$fold" ;;
    eval) evaluate "$fold" ;;
    *) echo "unknown stage '$stage': use train or eval" >&2; exit 2 ;;
  esac
done
