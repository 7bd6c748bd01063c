#!/usr/bin/env bash
# The main job on the embedded default data: simulate a catalogue sequence, then evaluate against it.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install.sh
SEQ="${1:-synthetic_short/campus_handheld_os1_64}"
OUT="out/$(echo "$SEQ" | tr '/' '_')"
lobench simulate "$SEQ" --out "$OUT" --force
lobench evaluate "$OUT/ground_truth.csv" --gt "$OUT/ground_truth.csv" --window 10s
