# Lodestar: the HTTP planning service with its embedded Zenoh router and controller node.
#   docker build -t lodestar .
#   docker run -p 8000:8000 -p 7447:7447 -v lodestar-data:/data lodestar
# docs/operations.md: what each line is for, compose.yaml, and how this was tested without a Docker engine.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/lodestar/numba

# the runtime user (no root at run time); it owns the data and numba cache directories
RUN useradd --system --uid 10001 --user-group --home-dir /home/lodestar --create-home lodestar \
    && mkdir -p /data /var/cache/lodestar/numba \
    && chown -R lodestar:lodestar /data /var/cache/lodestar

WORKDIR /app
COPY pyproject.toml README.md ./
COPY planning ./planning
COPY service ./service
COPY clients ./clients
COPY bench ./bench
COPY scenarios ./scenarios
RUN pip install . && rm -rf /root/.cache

USER lodestar
# compile every numba kernel now, into NUMBA_CACHE_DIR, as the runtime user: the container starts warm
RUN lodestar warmup

# Every lodestar command reads LODESTAR_* (service/settings.py): listen on all interfaces inside the
# container, HTTP and Zenoh, so the published ports are reachable.
ENV LODESTAR_DATA_DIR=/data \
    LODESTAR_HOST=0.0.0.0 \
    LODESTAR_PORT=8000 \
    LODESTAR_ZENOH_LISTEN='["tcp/0.0.0.0:7447"]'
VOLUME /data
EXPOSE 8000 7447

HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('LODESTAR_PORT', '8000') + '/healthz', timeout=2).status == 200 else 1)"]

CMD ["lodestar", "serve"]
