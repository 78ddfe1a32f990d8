# rlqr: API and worker in one image (the command chooses which).
# Untested here: this machine kind runs no Docker engine.
FROM python:3.11-slim

WORKDIR /srv/rlqr
COPY pyproject.toml README.md ./
COPY robustlqr ./robustlqr
COPY app ./app
COPY worker ./worker
COPY cli ./cli
RUN pip install --no-cache-dir .
# The robust layer's compiled kernel, into numba's cache in the image (about a minute).
RUN python -c 'import robustlqr.layers; robustlqr.layers.compile_kernels()'

ENV RLQR_DATABASE_URL=sqlite:////data/rlqr.db
VOLUME /data
# Port 8000 is for the proxy (docker/nginx.conf), which compose.yaml publishes in its place.
EXPOSE 8000
CMD ["rlqr", "serve", "--host", "0.0.0.0", "--port", "8000", "--key-file", "/data/rlqr-default.key"]
