#!/usr/bin/env bash
# Installs lo-bench with its test dependencies and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install.sh test
exec python3 -m pytest "$@"
