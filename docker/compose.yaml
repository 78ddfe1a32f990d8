# API + worker sharing one SQLite file on a volume:  docker compose -f docker/compose.yaml up
# The first start writes tenant 'default''s key to the volume: docker compose exec api cat /data/rlqr-default.key
services:
  api:
    build: {context: .., dockerfile: docker/Dockerfile}
    ports: ["8000:8000"]
    volumes: [rlqr-data:/data]
  worker:
    build: {context: .., dockerfile: docker/Dockerfile}
    command: ["rlqr", "worker"]
    volumes: [rlqr-data:/data]
    depends_on: [api]
volumes:
  rlqr-data:
