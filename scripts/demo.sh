#!/usr/bin/env bash
# The main job on the embedded default data: simulate a catalogue sequence, run lo_core
# (IMU dewarping) and the kiss-icp baseline on it, and evaluate both against ground truth.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install.sh
SEQ="${1:-synthetic_short/campus_handheld_os1_64}"
OUT="out/$(echo "$SEQ" | tr '/' '_')"
lobench simulate "$SEQ" --out "$OUT/data" --force
lobench odometry "$OUT/data" --set dewarp.method=imu --out "$OUT/lo_core.csv"
lobench odometry "$OUT/data" --pipeline kiss_icp --out "$OUT/kiss_icp.csv"
for pipeline in lo_core kiss_icp; do
  echo "== $pipeline"
  lobench evaluate "$OUT/$pipeline.csv" --gt "$OUT/data/ground_truth.csv" --window 10s
done
