#!/usr/bin/env bash
# Reproduces locnet/weights/locnet_weights.pt (package data): the paper's LocNet network (16/32 channels, 20-d),
# trained the way LocNet++ is (tools/train_locnetpp.sh): on its domain-randomized drives of the training family
# (procedural worlds 31-38, never the evaluation routes or the held-out family; HDL-64, VLP-16 and OS1-128, later
# sessions with changes and lateral offsets), one augmented copy of every scan (train.augment) and hard negatives.
# The image's rows are elevations (representation.ring_rows=elevation): each sensor's rings land on the rows of
# their angle, so the same network serves every sensor.
# Usage: tools/train_weights.sh [WORK_DIR [--set KEY=VALUE ...]]   (default /tmp/locnet_dr; ~2 MB per simulated
# scan, 12 GB in all). Settings after WORK_DIR go to `locnet-slam train` after the recipe's; OUT=PATH writes the
# weights elsewhere, e.g. the paper's channel counts:
#   OUT=/tmp/locnet_50_100.pt tools/train_weights.sh /tmp/locnet_dr --set model.conv1_channels=50 --set model.conv2_channels=100
# The augmented copies draw their noise from a generator seeded by each log's absolute path
# (slam.representation_cache): the default folder is the one the shipped weights were trained in, and reproduces
# them bit for bit; another folder gives other augmented copies and slightly other weights.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK="${1:-/tmp/locnet_dr}"
shift $(( $# > 0 ? 1 : 0 ))
SLAM="${SLAM:-.venv/bin/locnet-slam}"
mkdir -p "$WORK"
DATA=()
source tools/training_drives.sh
OUT="${OUT:-locnet/weights/locnet_weights.pt}"
"$SLAM" train "${DATA[@]}" --out "$OUT" --set representation.ring_rows=elevation --set train.hard_negatives=0.5 --set train.augment.copies=1 \
  --set train.max_positives=11000 --set train.epochs=6 --set train.threads=2 "$@"   # writes the .yaml beside it too
rm -f "${OUT%.pt}.resume.pt"   # optimizer state for --resume: not shipped
