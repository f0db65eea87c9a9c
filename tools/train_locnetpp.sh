#!/usr/bin/env bash
# Reproduces locnet/weights/locnetpp_weights.pt (package data): simulate the training drives (procedural worlds of
# the training family, never the evaluation routes or the held-out family), then train LocNet++ on them with
# augmented copies of every scan and hard negatives. Domain randomization: three sensors (HDL-64, VLP-16,
# OS1-128), sessions with changes and wider lateral offsets, sessions of one world seen by another sensor; the
# augmentation (train.augment) adds range noise, dropout, missing rings and sectors, tilt, mount height, heading.
# Usage: tools/train_locnetpp.sh [WORK_DIR [--set KEY=VALUE ...]]   (default /tmp/locnetpp_train; ~2 MB per
# simulated scan). Settings after WORK_DIR go to `locnet-slam train` after the recipe's; OUT=PATH writes the weights
# elsewhere (as tools/train_weights.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
WORK="${1:-/tmp/locnetpp_train}"
shift $(( $# > 0 ? 1 : 0 ))
SLAM="${SLAM:-.venv/bin/locnet-slam}"
mkdir -p "$WORK"
DATA=()
source tools/training_drives.sh
OUT="${OUT:-locnet/weights/locnetpp_weights.pt}"
"$SLAM" train "${DATA[@]}" --out "$OUT" --set model.method=locnet++ --set model.fingerprint_dim=32 \
  --set model.conv1_channels=32 --set model.conv2_channels=32 --set model.hidden=128 --set model.polar_frequencies=8 \
  --set train.hard_negatives=0.5 --set train.augment.copies=1 --set train.max_positives=11000 --set train.epochs=8 \
  --set train.learning_rate=0.002 --set train.threads=1 "$@"
rm -f "${OUT%.pt}.resume.pt"   # optimizer state for --resume: not shipped
