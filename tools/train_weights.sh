#!/usr/bin/env bash
# Reproduces locnet/weights/locnet_weights.pt (package data): the paper's LocNet network (16/32 channels, 20-d),
# trained the way LocNet++ is (tools/train_locnetpp.sh): on its domain-randomized drives of the training family
# (procedural worlds 31-38, never the evaluation routes or the held-out family; HDL-64, VLP-16 and OS1-128, later
# sessions with changes and lateral offsets), one augmented copy of every scan (train.augment) and hard negatives.
# VLP-16 scans fill rings 0-15 of the 64-row image, so the same network serves every sensor.
# Usage: tools/train_weights.sh [WORK_DIR]   (default /tmp/locnet_train; ~2 MB per simulated scan)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK="${1:-/tmp/locnet_train}"
SLAM="${SLAM:-.venv/bin/locnet-slam}"
mkdir -p "$WORK"
DATA=()
simulate() {  # world/route seed, sensor, session, lateral offset of the session's driving line (m)
  local out="$WORK/p$1-$2-s$3"
  [ -d "$out" ] || "$SLAM" simulate --route "procedural:$1" --seed "$1" --sensor "$2" --session "$3" --frames ::4 \
    --set "sim.lateral_offset=$4" --out "$out"
  DATA+=(--data "$out")
}
simulate 31 hdl64 0 0.3; simulate 31 hdl64 1 1.5
simulate 32 hdl64 0 0.3; simulate 32 vlp16 1 1.0
simulate 33 vlp16 0 0.3; simulate 33 vlp16 1 1.0
simulate 34 os1-128 0 0.3; simulate 34 hdl64 2 1.5
simulate 35 hdl64 0 0.3; simulate 35 os1-128 1 1.0
simulate 36 hdl64 0 0.3; simulate 36 hdl64 1 2.0
simulate 37 hdl64 0 0.3; simulate 37 vlp16 1 1.0
simulate 38 os1-128 0 0.3; simulate 38 hdl64 1 1.5
OUT=locnet/weights/locnet_weights.pt
"$SLAM" train "${DATA[@]}" --out "$OUT" --set train.hard_negatives=0.5 --set train.augment.copies=1 \
  --set train.max_positives=11000 --set train.epochs=6 --set train.threads=2   # writes locnet_weights.yaml too
rm -f "${OUT%.pt}.resume.pt"   # optimizer state for --resume: not shipped
