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
# The robust layer's compiled kernels, into numba's cache beside them in the image (about 4
# minutes on 2 cores), readable by all. The service runs as a user who cannot write there: the
# kernels load that cache read-only (robustlqr/layers/_kernel_cache.py), they do not compile
# again into a home directory at each container's start.
RUN python -c 'from robustlqr.layers import compile_kernels; compile_kernels(progress=print)' \
    && chmod -R a+rX "$(python -c 'import robustlqr, os; print(os.path.dirname(robustlqr.__file__))')"
RUN useradd --system --uid 10001 --home-dir /nonexistent --no-create-home rlqr \
    && mkdir /data && chown rlqr /data
USER rlqr

ENV RLQR_DATABASE_URL=sqlite:////data/rlqr.db
VOLUME /data
# Port 8000 is for the proxy (docker/nginx.conf), which compose.yaml publishes in its place.
EXPOSE 8000
CMD ["rlqr", "serve", "--host", "0.0.0.0", "--port", "8000", "--key-file", "/data/rlqr-default.key"]
