# The training cluster: Redis + one learner + N actors + an evaluator + the API, on the host's network.
#   export REDIS_PASSWORD=... CRAR_API_TOKEN=...
#   docker compose up -d --build --scale actor=2     (Compose v2)
#   docker-compose up -d --build --scale actor=2     (docker-compose 1.29: the same file)
# Without an image registry: build a base with debootstrap and use the crar image as Redis too,
#   CRAR_BASE_IMAGE=crar-base:bookworm CRAR_REDIS_IMAGE=crar:latest (docs/DEPLOY.md).
# tests/e2e/compose.py brings exactly this up in CI; tests/test_deploy.py also runs every
# service's command with its environment as local processes.
# Ports on the host: Redis ${CRAR_REDIS_PORT:-6390} (bound to 127.0.0.1, password), API ${CRAR_API_PORT:-8000}.

x-crar-env: &crar-env
  CRAR_REDIS_URL: redis://:${REDIS_PASSWORD:-change-me}@127.0.0.1:${CRAR_REDIS_PORT:-6390}/0
  CRAR_RUN_ID: ${CRAR_RUN_ID:-default}
  CRAR_VARIANT: ${CRAR_VARIANT:-crar}
  CRAR_SEED: ${CRAR_SEED:-0}
  CRAR_LOG_LEVEL: INFO
  CRAR_HEARTBEAT_FILE: /tmp/crar.alive

services:
  redis:
    image: ${CRAR_REDIS_IMAGE:-redis:7.2-alpine}
    network_mode: host
    command: ["redis-server", "--port", "${CRAR_REDIS_PORT:-6390}", "--bind", "127.0.0.1",
              "--requirepass", "${REDIS_PASSWORD:-change-me}", "--dir", "/data",
              "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli -p ${CRAR_REDIS_PORT:-6390} -a \"$$REDIS_PASSWORD\" --no-auth-warning ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    environment:
      REDIS_PASSWORD: ${REDIS_PASSWORD:-change-me}
    restart: unless-stopped

  learner:
    build:
      context: .
      network: host
      args:
        BASE_IMAGE: ${CRAR_BASE_IMAGE:-python:3.11-slim}
    image: crar:latest
    network_mode: host
    command: ["crar", "learner"]
    environment:
      <<: *crar-env
      CRAR_CHECKPOINT_DIR: /data/checkpoints
      CRAR_CHECKPOINT_EVERY: ${CRAR_CHECKPOINT_EVERY:-2000}
      # torch threads: at most the cores the actors leave free (the e2e test on 2 cores: 1)
      CRAR_TORCH_THREADS: ${CRAR_LEARNER_THREADS:-2}
      CRAR_TENSORBOARD_DIR: /data/tensorboard
    volumes:
      - checkpoints:/data
    depends_on:
      redis:
        condition: service_healthy
    healthcheck: &alive
      test: ["CMD", "crar", "alive", "/tmp/crar.alive", "--max-age", "120"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 60s
    restart: unless-stopped

  actor:
    image: crar:latest
    network_mode: host
    command: ["crar", "actor"]
    environment:
      <<: *crar-env
    depends_on:
      redis:
        condition: service_healthy
      learner:
        condition: service_started
    deploy:
      replicas: 2
      resources:
        limits:
          cpus: "1.0"
    healthcheck: *alive
    restart: unless-stopped

  # the periodic validation (eval records in the learner's metrics.jsonl); idle between validations
  evaluator:
    image: crar:latest
    network_mode: host
    command: ["crar", "evaluator"]
    environment:
      <<: *crar-env
    depends_on:
      redis:
        condition: service_healthy
      learner:
        condition: service_started
    deploy:
      resources:
        limits:
          cpus: "1.0"
    healthcheck: *alive
    restart: unless-stopped

  api:
    image: crar:latest
    network_mode: host
    command: ["crar", "api", "--host", "0.0.0.0", "--port", "${CRAR_API_PORT:-8000}"]
    environment:
      <<: *crar-env
      CRAR_CHECKPOINT: /data/checkpoints
      CRAR_API_TOKEN: ${CRAR_API_TOKEN:?set CRAR_API_TOKEN for the API}
    volumes:
      - checkpoints:/data:ro
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:${CRAR_API_PORT:-8000}/readyz', timeout=3).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 12
    restart: unless-stopped

volumes:
  redis-data:
  checkpoints:
