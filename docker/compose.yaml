# demcal with the API and a separate worker service on one SQLite volume.
#   DEMCAL_API_TOKEN=change-me docker compose -f docker/compose.yaml up --build
# (the API listens on 0.0.0.0 inside the container and refuses to start without a token)
#   docker compose -f docker/compose.yaml up --scale worker=3     # more workers
# The database and numba's compiled-kernel cache live on the shared "demcal-data" volume, so
# both survive restarts and only the first worker ever compiles the kernels.
name: demcal

x-demcal: &demcal
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: demcal:latest
  environment:
    DEMCAL_DB_PATH: /data/demcal.sqlite
    DEMCAL_DATA_DIR: /data/files
    NUMBA_CACHE_DIR: /data/numba-cache
    DEMCAL_LEASE_SECONDS: "60"
    DEMCAL_API_TOKEN: ${DEMCAL_API_TOKEN:-}
  volumes:
    - demcal-data:/data
  restart: unless-stopped

services:
  service:
    <<: *demcal
    # the API only; the workers run as their own service below
    command: ["demcal", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    ports:
      - "127.0.0.1:8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/v1/health')"]
      interval: 10s
      timeout: 5s
      retries: 5

  worker:
    <<: *demcal
    command: ["demcal", "worker"]
    depends_on:
      service:
        condition: service_healthy
    stop_signal: SIGTERM
    stop_grace_period: 30s

volumes:
  demcal-data:
