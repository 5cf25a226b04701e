# A router, the service and two controller workers (docs/operations.md, docs/sharding.md).
#   docker compose up --build
# The router is the one `lodestar serve` embeds (one router per machine): the `service` container runs it with
# the HTTP service and its own controller node; `worker-a` and `worker-b` join it as Zenoh clients, and the live
# workers share the robots (rendezvous hashing over their liveliness tokens).
name: lodestar

x-lodestar: &lodestar
  build: .
  image: lodestar:latest
  restart: unless-stopped
  environment: &env
    LODESTAR_DATA_DIR: /data
    LODESTAR_RATE_HZ: "20"

services:
  # The HTTP service with the Zenoh router embedded (listens on 0.0.0.0:7447 inside the network) and its own
  # controller node: worker 1.
  service:
    <<: *lodestar
    command: ["lodestar", "serve"]
    ports:
      - "8000:8000"
      - "7447:7447"
    volumes:
      - lodestar-data:/data
    environment:
      <<: *env
      LODESTAR_HOST: 0.0.0.0
      LODESTAR_ZENOH_LISTEN: '["tcp/0.0.0.0:7447"]'

  # Two more controller workers joining the router as clients; the live workers share the robots.
  worker-a:
    <<: *lodestar
    command: ["lodestar", "controller", "--node-id", "worker-a", "--metrics-port", "9464",
              "--metrics-host", "0.0.0.0"]
    depends_on:
      service:
        condition: service_healthy
    volumes:
      - lodestar-data:/data
    environment:
      <<: *env
      LODESTAR_ZENOH_CONNECT: '["tcp/service:7447"]'
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9464/metrics', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 3

  worker-b:
    <<: *lodestar
    command: ["lodestar", "controller", "--node-id", "worker-b", "--metrics-port", "9464",
              "--metrics-host", "0.0.0.0"]
    depends_on:
      service:
        condition: service_healthy
    volumes:
      - lodestar-data:/data
    environment:
      <<: *env
      LODESTAR_ZENOH_CONNECT: '["tcp/service:7447"]'
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9464/metrics', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 3

volumes:
  lodestar-data:
