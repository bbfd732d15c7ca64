#!/usr/bin/env bash
# The paper's comparison at the paper's budgets (issue 36): the paper's `share` label and our
# `log_count` trained long on S1 fold 1, and PC-NBV at the paper's F = 8,000 annotated
# states. Resumable by stage: rerun after a stop; a finished stage is skipped, a stopped
# training continues from its last checkpoint (one every 500 iterations), a stopped
# evaluation from its journal. Spans sessions: only OUT's run directories carry the state.
#   scripts/fidelity.sh long LABEL [T]     SSL-NBV, fast preset, S1 fold 1, to T (default
#       20,000), a snapshot every 2,500
#   scripts/fidelity.sh curve LABEL K...   snapshots K scored on fold 1's 50 test cycles
#   scripts/fidelity.sh pcnbv FOLD         PC-NBV, F = 8,000 (A_off = 264,000), 20 epochs,
#       then scored on the fold's 50 test cycles
# OUT (default runs/fid) holds the runs, SSLNBV is the command (default .venv/bin/sslnbv),
# WORKERS the evaluation processes (default 0: all cores).
set -euo pipefail
OUT=${OUT:-runs/fid}; SSLNBV=${SSLNBV:-.venv/bin/sslnbv}
stage=$1; shift

resume() { [ -f "$1/checkpoint.pt" ] && echo --resume || true; }

score() {  # fold, out, planner options...
  local fold=$1 o=$2; shift 2
  [ -f "$o/summary.json" ] && return
  $SSLNBV evaluate --scenario s1 --folds "$fold" --reps 50 --seed 0 \
    --workers "${WORKERS:-0}" "$@" --out "$o"
}

case $stage in
  long) label=$1 T=${2:-20000} d=$OUT/$1-t20k
        [ -f "$d/checkpoint-$T.pt" ] && exit 0
        $SSLNBV train --method sslnbv --scenario s1 --fold 1 --preset fast --iterations "$T" \
          --label "$label" --seed 0 --set "snapshot_at=$(seq -s, 2500 2500 "$T")" \
          --set checkpoint_every=500 $(resume "$d") --out "$d" ;;
  curve) label=$1; shift
        for k in "$@"; do
          score 1 "$OUT/curve/eval/$label-$k" --planner "sslnbv@$OUT/$label-t20k/checkpoint-$k.pt"
        done ;;
  pcnbv) fold=$1 d=$OUT/pcnbv-f8000/fold$1
        [ -f "$d/checkpoint.pt" ] && [ -f "$d/done" ] || {
          $SSLNBV train --method pcnbv --scenario s1 --fold "$fold" --preset fast --samples 8000 \
            --seed 0 $(resume "$d") --out "$d" && touch "$d/done"; }
        score "$fold" "$OUT/pcnbv-f8000/eval/fold$fold" --planner "pcnbv@$d/checkpoint.pt" ;;
  *) echo "usage: $0 long|curve|pcnbv ..." >&2; exit 2 ;;
esac
