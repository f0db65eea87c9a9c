#!/usr/bin/env bash
# Reproduces locnet/weights/locnet_weights.pt (package data): simulate the training drives (procedural worlds,
# never the evaluation routes), then train LocNet on them. HDL-64 and VLP-16 drives train one set of weights:
# VLP-16 scans fill rings 0-15 of the 64-row image (the rest stay zero), so the same network serves both sensors.
# Usage: tools/train_weights.sh [WORK_DIR]   (default /tmp/locnet_train; ~2 MB per simulated scan)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK="${1:-/tmp/locnet_train}"
SLAM=".venv/bin/locnet-slam"
mkdir -p "$WORK"
DATA=()
simulate() {  # route seed sensor session
  local out="$WORK/p$2-$3-s$4"
  [ -d "$out" ] || "$SLAM" simulate --route "procedural:$2" --seed "$2" --sensor "$3" --session "$4" --frames ::4 --out "$out"
  DATA+=(--data "$out")
}
for seed in 11 12 13; do for session in 0 1; do simulate procedural "$seed" hdl64 "$session"; done; done
for session in 0 1; do simulate procedural 14 vlp16 "$session"; done
OUT=locnet/weights/locnet_weights.pt
"$SLAM" train "${DATA[@]}" --out "$OUT"   # writes locnet/weights/locnet_weights.yaml (its config) too
rm -f "${OUT%.pt}.resume.pt"   # optimizer state for --resume: not shipped
