# One image for every lo-bench process in docker-compose.yml: the API, the workers, the scheduler.
#   docker build -t lobench .
#   docker run --rm lobench lobench datasets list
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_ROOT_USER_ACTION=ignore \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LOBENCH_DATA=/data \
    LOBENCH_CACHE_DIR=/cache \
    NUMBA_CACHE_DIR=/cache/numba

# alembic.ini sits at the repository root, so `alembic upgrade head` runs from here
WORKDIR /app
COPY . /app

# Debian packages and Python packages both come from the one install script, so the image and a
# developer's machine cannot drift apart. The pip cache mount spares a rebuild after a code change
# from downloading every wheel again. Bytecode is compiled now because the code is read-only at run time.
RUN --mount=type=cache,target=/root/.cache/pip \
    LOBENCH_VENV=none scripts/install.sh \
 && rm -rf /var/lib/apt/lists/* \
 && python -m compileall -q lo_core service worker migrations

# The code stays root-owned and read-only; the process may write only to the cache (and /data when
# it is not mounted read-only). Numba's kernel cache lives in /cache too: the source tree is not
# writable, and workers sharing one cache volume compile each kernel once.
RUN useradd --system --user-group --uid 10001 --create-home --home-dir /home/lobench lobench \
 && mkdir -p /data /cache/numba \
 && chown -R lobench:lobench /data /cache
USER lobench
VOLUME ["/data", "/cache"]

EXPOSE 8000
CMD ["lobench", "serve", "--host", "0.0.0.0"]
