# The training cluster: redis + learner + N actors + the API.
#   export REDIS_PASSWORD=... CRAR_API_TOKEN=...
#   docker compose up --build            (2 actors)
#   docker compose up --scale actor=6    (more actors)
# tests/test_deploy.py runs every service's command with its environment as local processes.

x-crar-env: &crar-env
  CRAR_REDIS_URL: redis://:${REDIS_PASSWORD:-change-me}@redis:6379/0
  CRAR_RUN_ID: ${CRAR_RUN_ID:-default}
  CRAR_VARIANT: ${CRAR_VARIANT:-crar}
  CRAR_SEED: ${CRAR_SEED:-0}
  CRAR_LOG_LEVEL: INFO

services:
  redis:
    image: redis:7.2-alpine
    command: ["redis-server", "--requirepass", "${REDIS_PASSWORD:-change-me}", "--appendonly", "yes",
              "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli -a \"$$REDIS_PASSWORD\" --no-auth-warning ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    environment:
      REDIS_PASSWORD: ${REDIS_PASSWORD:-change-me}
    restart: unless-stopped
    # not published to the host: only the services on this network reach it

  learner:
    build: .
    image: crar:latest
    command: ["crar", "learner"]
    environment:
      <<: *crar-env
      CRAR_CHECKPOINT_DIR: /data/checkpoints
      CRAR_TENSORBOARD_DIR: /data/tensorboard
    volumes:
      - checkpoints:/data
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  actor:
    image: crar:latest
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
    restart: unless-stopped

  api:
    image: crar:latest
    command: ["crar", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *crar-env
      CRAR_CHECKPOINT: /data/checkpoints
      CRAR_API_TOKEN: ${CRAR_API_TOKEN:?set CRAR_API_TOKEN for the API}
    volumes:
      - checkpoints:/data:ro
    ports:
      - "${CRAR_API_PORT:-8000}:8000"
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 12
    restart: unless-stopped

volumes:
  redis-data:
  checkpoints:
