# Sourced by the other scripts: where lo-bench's Python environment is, and how to use it.
#   LOBENCH_VENV     the virtual environment (default: .venv at the repository root); "none" installs
#                    into the Python itself, as the Docker image does
#   LOBENCH_PYTHON   the Python that creates it (default: the first python3 on the PATH)
# After sourcing: LOBENCH_VENV is an absolute path or "none", and lobench_activate puts the
# environment's bin/ first on the PATH (the tests start `lobench` and `celery` by name).

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LOBENCH_VENV="${LOBENCH_VENV:-$repo_root/.venv}"
if [ "$LOBENCH_VENV" != "none" ]; then
  case "$LOBENCH_VENV" in /*) ;; *) LOBENCH_VENV="$repo_root/$LOBENCH_VENV" ;; esac
fi

lobench_activate() {
  if [ "$LOBENCH_VENV" = "none" ]; then return 0; fi
  if [ ! -x "$LOBENCH_VENV/bin/python" ]; then
    echo "lo-bench: no environment at $LOBENCH_VENV; run scripts/install.sh first" >&2
    return 1
  fi
  export VIRTUAL_ENV="$LOBENCH_VENV"
  export PATH="$LOBENCH_VENV/bin:$PATH"
  hash -r
}
