# lo-bench as a service: PostgreSQL, Redis, the HTTP API, any number of workers, one scheduler.
#   docker compose up -d --build
#   docker compose run --rm api lobench token create me
#   docker compose up -d --scale worker=8
# Every setting is a LOBENCH_* environment variable (service/core/config.py, table in the README's
# "Deploying" section). Put overrides in an optional .env file beside this one: it is read for the
# ${...} values below (POSTGRES_PASSWORD, HOST_DATA_DIR) and passed to every lo-bench container.
name: lobench

x-lobench-env: &lobench-env
  LOBENCH_DATABASE_URL: postgresql+psycopg://lobench:${POSTGRES_PASSWORD:-lobench}@postgres:5432/lobench
  LOBENCH_BROKER_URL: redis://redis:6379/0
  # datasets as docs/data-sources.md lays them out: /data/<dataset>/<sequence>/...
  LOBENCH_DATA: /data
  # IMU graphs, rendered simulator scans and Numba kernels, shared by all workers
  LOBENCH_CACHE_DIR: /cache
  NUMBA_CACHE_DIR: /cache/numba

x-lobench: &lobench
  build: .
  environment: *lobench-env
  env_file:
    - path: .env
      required: false
  restart: unless-stopped

x-services-ready: &services-ready
  postgres:
    condition: service_healthy
  redis:
    condition: service_healthy

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: lobench
      POSTGRES_DB: lobench
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-lobench}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      # over TCP: during its first initialisation the server answers on the socket only, and is
      # then restarted, so a socket check would report it ready too early
      test: ["CMD", "pg_isready", "-h", "127.0.0.1", "-U", "lobench", "-d", "lobench"]
      interval: 5s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  redis:
    image: redis:7
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  api:
    <<: *lobench
    # the schema is migrated here, once, before anything serves; workers wait for this service
    command: ["sh", "-c", "alembic upgrade head && exec lobench serve --host 0.0.0.0 --port 8000 --no-migrate"]
    ports:
      - "8000:8000"
    volumes:
      # submitting a spec opens its sequences (names, globs, data digests)
      - ${HOST_DATA_DIR:-data}:/data:ro
    depends_on: *services-ready
    healthcheck:
      # python:3.11-slim has no curl; urlopen raises on the 503 of a degraded service
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 5
      start_period: 60s

  worker:
    <<: *lobench
    # scaled with --scale worker=N: no container_name and no host ports, so replicas never collide
    command: ["lobench", "worker", "--concurrency", "1"]
    volumes:
      - ${HOST_DATA_DIR:-data}:/data:ro
      - cache:/cache
    depends_on:
      <<: *services-ready
      api:
        condition: service_healthy

  scheduler:
    <<: *lobench
    # beat plus a worker on the control queue only: it puts each submission's runs on the queue
    # (the API sends it one message), schedules the reconciler every LOBENCH_RECONCILE_EVERY_S
    # and runs it at once (never behind queued runs), and computes no runs, so `--scale worker=N`
    # means N computing workers. One is enough: a second would only reconcile twice, harmlessly.
    command: ["lobench", "worker", "--beat", "--queues", "lobench.control", "--concurrency", "1"]
    deploy:
      replicas: 1
    depends_on:
      <<: *services-ready
      api:
        condition: service_healthy

volumes:
  data:
  cache:
  pgdata:
