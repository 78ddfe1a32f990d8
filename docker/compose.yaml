# Untested here: this machine kind runs no Docker engine.
#
# Embedded (SQLite on a volume), API and one worker:
#   docker compose -f docker/compose.yaml up
# Scale-out (PostgreSQL, the API and four workers):
#   RLQR_DATABASE_URL=postgresql+psycopg://rlqr:rlqr@postgres:5432/rlqr \
#     docker compose -f docker/compose.yaml --profile postgres up --scale worker=4
# The first start writes tenant 'default''s key to the volume:
#   docker compose -f docker/compose.yaml exec api cat /data/rlqr-default.key
x-rlqr: &rlqr
  build: {context: .., dockerfile: docker/Dockerfile}
  environment:
    RLQR_DATABASE_URL: ${RLQR_DATABASE_URL:-sqlite:////data/rlqr.db}
  volumes: [rlqr-data:/data]
  depends_on:
    postgres: {condition: service_healthy, required: false}
services:
  api:
    <<: *rlqr
    ports: ["8000:8000"]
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
