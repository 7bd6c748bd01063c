#!/usr/bin/env bash
# The main job on the embedded default data: the quickstart ablation (does dewarping help?)
# on three short synthetic twins, with kiss-icp for reference, on 2 local processes into
# SQLite (lobench-results/lobench.db). Prints the ablation table and the leaderboard.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install.sh
source scripts/python_env.sh
lobench_activate
lobench run "${1:-examples/quickstart.yaml}" --workers "${LOBENCH_WORKERS:-2}"
