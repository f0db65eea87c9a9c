# Sourced by tools/train_weights.sh and tools/train_locnetpp.sh: simulates the shipped weights' training drives into
# $WORK with $SLAM and appends a --data argument per drive to DATA. All of the training (`town`) world family, never
# an evaluation route or the held-out family: procedural worlds 31-38 (world seed = route seed), every 4th scan, two
# drives per world with HDL-64, VLP-16 and OS1-128 profiles, later sessions (1, 2) with their changes and lateral
# offsets up to 1-2 m, and worlds whose second drive uses another sensor than the first.
simulate() {  # world/route seed, sensor, session, lateral offset of the session's driving line (m)[, scan step]
  local step="${5:-4}" out="$WORK/p$1-$2-s$3"
  [ "$step" = 4 ] || out="$out-e$step"
  [ -d "$out" ] || "$SLAM" simulate --route "procedural:$1" --seed "$1" --sensor "$2" --session "$3" --frames "::$step" \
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
if [ "${MORE_WORLDS:-0}" = 1 ]; then  # an experiment, not the shipped recipe: 16 drives of 8 more worlds, every 8th scan
  simulate 39 hdl64 0 0.3 8; simulate 39 vlp16 1 1.5 8
  simulate 40 hdl64 0 0.3 8; simulate 40 hdl64 1 1.0 8
  simulate 41 os1-128 0 0.3 8; simulate 41 hdl64 1 1.0 8
  simulate 42 vlp16 0 0.3 8; simulate 42 hdl64 2 1.5 8
  simulate 43 hdl64 0 0.3 8; simulate 43 os1-128 1 1.0 8
  simulate 44 hdl64 0 0.3 8; simulate 44 vlp16 1 2.0 8
  simulate 45 os1-128 0 0.3 8; simulate 45 hdl64 1 1.0 8
  simulate 46 hdl64 0 0.3 8; simulate 46 hdl64 2 1.5 8
fi
