#!/usr/bin/env bash
# Reproduces locnet/weights/locnetpp_weights.pt (package data): simulate the training drives (procedural worlds of
# the training family, never the evaluation routes or the held-out family), then train LocNet++ on them with
# augmented copies of every scan and hard negatives. Domain randomization: three sensors (HDL-64, VLP-16,
# OS1-128), sessions with changes and wider lateral offsets, sessions of one world seen by another sensor; the
# augmentation (train.augment) adds range noise, dropout, missing rings and sectors, tilt, mount height, heading.
# Usage: tools/train_locnetpp.sh [WORK_DIR]   (default /tmp/locnetpp_train; ~2 MB per simulated scan)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK="${1:-/tmp/locnetpp_train}"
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
OUT=locnet/weights/locnetpp_weights.pt
"$SLAM" train "${DATA[@]}" --out "$OUT" --set model.method=locnet++ --set model.fingerprint_dim=32 \
  --set model.conv1_channels=32 --set model.conv2_channels=32 --set model.hidden=128 --set model.polar_frequencies=8 \
  --set train.hard_negatives=0.5 --set train.augment.copies=1 --set train.max_positives=11000 --set train.epochs=8 \
  --set train.learning_rate=0.002 --set train.threads=1
rm -f "${OUT%.pt}.resume.pt"   # optimizer state for --resume: not shipped
