#!/usr/bin/env bash
# Installs lo-bench with its test dependencies into its environment and runs the whole test suite there.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install.sh test
source scripts/python_env.sh
lobench_activate
# two processes, one per core of the machine the budget is measured on (LOBENCH_TEST_PROCESSES to change;
# 0 runs in this process, e.g. to debug with pdb)
processes="${LOBENCH_TEST_PROCESSES:-2}"
if [ "$processes" = "0" ]; then exec python3 -m pytest "$@"; fi
exec python3 -m pytest -n "$processes" "$@"
