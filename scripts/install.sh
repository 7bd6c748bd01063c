#!/usr/bin/env bash
# Installs everything lo-bench needs on a Debian or Ubuntu machine: system packages, then the Python
# package into a virtual environment of the project's own (.venv at the repository root, reused when
# present), so a stock Debian Python (which refuses system-wide pip installs, PEP 668) works too.
#   scripts/install.sh          runtime only (with evalio's compiled pipelines)
#   scripts/install.sh test     plus the test dependencies
# Settings (environment): LOBENCH_PYTHON, the Python to build the environment with (default: the first
# python3 on the PATH); LOBENCH_VENV, where the environment goes ("none": into that Python itself, as the
# Docker image does).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/python_env.sh

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
apt_install() {
  echo "lo-bench: installing Debian packages: $*"
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "$@"
}

# Debian packages the project needs; the tests also need chromium (the dashboard's page tests drive it
# through Playwright), which the runtime image goes without.
APT_PACKAGES=()
if [ "${1:-}" = "test" ]; then APT_PACKAGES+=(chromium); fi
missing=()
for p in "${APT_PACKAGES[@]+"${APT_PACKAGES[@]}"}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ "${#missing[@]}" -gt 0 ]; then apt_install "${missing[@]}"; fi

# The Python: 3.11 or newer (pyproject.toml's requires-python), said out loud with where it lives
python="${LOBENCH_PYTHON:-python3}"
if ! python_path="$(command -v "$python")"; then
  echo "lo-bench: no $python on the PATH. lo-bench needs Python 3.11 or newer: on Debian 12 or Ubuntu 23.04+," >&2
  echo "  'apt-get install python3 python3-venv'; elsewhere see https://www.python.org/downloads/," >&2
  echo "  then point LOBENCH_PYTHON at it." >&2
  exit 1
fi
version="$("$python_path" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
full_version="$("$python_path" -c 'import platform; print(platform.python_version())')"
if ! "$python_path" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "lo-bench: $python_path is Python $full_version; lo-bench needs Python 3.11 or newer." >&2
  echo "  Install one (Debian 12 and Ubuntu 23.04+ ship it as python3) and point LOBENCH_PYTHON at it." >&2
  exit 1
fi

# evalio's compiled pipelines (evalio/loam, evalio/genz, ...) are baselines the service offers, so the
# runtime (and the image) installs them too
extra="[evalio]"
[ "${1:-}" = "test" ] && extra="[evalio,test]"
pip_install() { "$1" -m pip install --quiet --disable-pip-version-check -e ".${extra}"; }

if [ "$LOBENCH_VENV" = "none" ]; then
  echo "lo-bench: Python $full_version ($python_path), installing into it (LOBENCH_VENV=none)"
  pip_install "$python_path"
  exit 0
fi

if [ -x "$LOBENCH_VENV/bin/python" ] && "$LOBENCH_VENV/bin/python" -c 'import sys' 2>/dev/null; then
  echo "lo-bench: reusing the environment $LOBENCH_VENV ($("$LOBENCH_VENV/bin/python" --version))"
else
  # Debian and Ubuntu split venv's pip bootstrap into a package of its own
  if ! "$python_path" -c 'import ensurepip, venv' 2>/dev/null; then
    real="$(readlink -f "$python_path")"
    if [ "${real#/usr/bin/}" != "$real" ] && command -v apt-get >/dev/null; then
      apt_install "python${version}-venv"
    else
      echo "lo-bench: $python_path (Python $version) has no venv module; install it or point LOBENCH_PYTHON" >&2
      echo "  at a Python that has (python -m venv must work)." >&2
      exit 1
    fi
  fi
  echo "lo-bench: Python $full_version ($python_path), creating the environment $LOBENCH_VENV"
  rm -rf "$LOBENCH_VENV"
  "$python_path" -m venv "$LOBENCH_VENV"
fi
pip_install "$LOBENCH_VENV/bin/python"
echo "lo-bench: installed. 'source ${LOBENCH_VENV#"$PWD"/}/bin/activate' puts lobench on your PATH" \
     "(or run ${LOBENCH_VENV#"$PWD"/}/bin/lobench)."
