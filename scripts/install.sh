#!/usr/bin/env bash
# Installs everything lo-bench needs on a Debian machine: system packages, then the Python package.
#   scripts/install.sh          runtime only (with evalio's compiled pipelines)
#   scripts/install.sh test     plus the test dependencies
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages the project needs; the tests also need chromium (the dashboard's page tests drive it
# through Playwright), which the runtime image goes without.
APT_PACKAGES=()
if [ "${1:-}" = "test" ]; then APT_PACKAGES+=(chromium); fi
if [ "${#APT_PACKAGES[@]}" -gt 0 ]; then
  missing=()
  for p in "${APT_PACKAGES[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if [ "${#missing[@]}" -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update
    $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
  fi
fi

# evalio's compiled pipelines (evalio/loam, evalio/genz, ...) are baselines the service offers, so the
# runtime (and the image) installs them too
extra="[evalio]"
[ "${1:-}" = "test" ] && extra="[evalio,test]"
python3 -m pip install --quiet --disable-pip-version-check -e ".${extra}"
