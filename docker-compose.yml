# Deployment: PostgreSQL + Redis + the API server + GPU workers, all sharing one data volume.
#
#   export LASST_API_TOKEN=$(python3 -c "import secrets; print(secrets.token_urlsafe(32))")
#   docker compose up -d --build
#   docker compose up -d --scale worker=3     # more workers on this host (one job each)
#
# Workers on other machines: `lasst worker` with the same LASST_DATABASE_URL, LASST_BROKER_URL
# and the same storage mounted as LASST_DATA_DIR (docs/service.md).

x-lasst-env: &lasst-env
  LASST_DATABASE_URL: postgresql+psycopg://lasst:${POSTGRES_PASSWORD:-lasst}@postgres:5432/lasst
  LASST_BROKER_URL: redis://redis:6379/0
  LASST_DATA_DIR: /data
  LASST_API_TOKEN: ${LASST_API_TOKEN:?set LASST_API_TOKEN (any long random string)}
  LASST_CLIP_MODEL: ${LASST_CLIP_MODEL:-openai/clip-vit-base-patch32}
  LASST_MAX_UPLOAD_MB: ${LASST_MAX_UPLOAD_MB:-200}
  LASST_JOB_TIME_LIMIT_S: ${LASST_JOB_TIME_LIMIT_S:-14400}
  HF_HOME: /data/hf-cache

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: lasst
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-lasst}
      POSTGRES_DB: lasst
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U lasst -d lasst"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  server:
    build: .
    image: lasst:latest
    # Applies the Alembic migrations, then serves the API (no embedded worker).
    command: ["lasst", "serve", "--no-worker", "--host", "0.0.0.0", "--port", "8000"]
    environment: *lasst-env
    ports:
      - "${LASST_PORT:-8000}:8000"
    volumes:
      - lasst-data:/data
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=5)"]
      interval: 10s
      timeout: 6s
      retries: 12
    restart: unless-stopped

  worker:
    image: lasst:latest
    # prefork with one child: Celery enforces the hard time limit; one job per GPU.
    command: ["lasst", "worker", "--pool", "prefork", "--concurrency", "1"]
    environment:
      <<: *lasst-env
      LASST_DEVICE: ${LASST_DEVICE:-auto}
    volumes:
      - lasst-data:/data
    depends_on:
      server:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    restart: unless-stopped
    stop_grace_period: 30s

volumes:
  pgdata:
  redisdata:
  lasst-data:
