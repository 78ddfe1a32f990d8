# Untested here: this machine kind runs no Docker engine.
#
# Embedded (SQLite on a volume), the proxy, the API and one worker:
#   docker compose -f docker/compose.yaml up
# Scale-out (PostgreSQL, the proxy, the API and four workers):
#   RLQR_DATABASE_URL=postgresql+psycopg://rlqr:rlqr@postgres:5432/rlqr \
#     docker compose -f docker/compose.yaml --profile postgres up --scale worker=4
# The first start writes tenant 'default''s key to the volume:
#   docker compose -f docker/compose.yaml exec api cat /data/rlqr-default.key
# The API answers on port 8000 of the host, through the proxy (nginx.conf) only.
x-rlqr: &rlqr
  build: {context: .., dockerfile: docker/Dockerfile}
  environment:
    RLQR_DATABASE_URL: ${RLQR_DATABASE_URL:-sqlite:////data/rlqr.db}
  volumes: [rlqr-data:/data]
  depends_on:
    postgres: {condition: service_healthy, required: false}
  restart: unless-stopped
  # Docker's default of 10 s before SIGKILL is shorter than the API's drain and a worker's
  # stop (up to 30 s each: a killed worker's fit waits out its lease instead of going back).
  stop_grace_period: 40s
services:
  proxy:
    image: nginx:1.28-alpine
    ports: ["8000:80"]
    volumes: ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    # nginx resolves `api` once, at start: restarted with the API, it follows a new address.
    depends_on:
      api: {condition: service_healthy, restart: true}
    restart: unless-stopped
  api:
    <<: *rlqr
    expose: ["8000"]
    # /healthz: the process answers (/readyz adds the database, its schema and a worker seen
    # lately: for a load balancer in front of several API containers, not for a restart).
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 5s
      retries: 12
  worker:
    <<: *rlqr
    command: ["rlqr", "worker"]
  postgres:
    profiles: [postgres]
    image: postgres:16
    environment: {POSTGRES_USER: rlqr, POSTGRES_PASSWORD: rlqr, POSTGRES_DB: rlqr}
    volumes: [rlqr-postgres:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "rlqr"]
      interval: 2s
      retries: 30
volumes:
  rlqr-data:
  rlqr-postgres:
