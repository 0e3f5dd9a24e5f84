# cathlab with Docker Compose: a Zenoh router, the slave, the tuner, the master and a Rerun web
# viewer, each in its own container on one bridge network. See docs/DEPLOY.md.
#
#   docker compose -p cathlab up --build --exit-code-from master   # the demo; ends with the master
#   CATHLAB_DELAY_MS=300 CATHLAB_TUNER=drl docker compose -p cathlab up --exit-code-from master
#   docker compose -f compose.yaml -f compose.secure.yaml ...       # TLS + passwords + ACL
#   docker compose -f compose.yaml -f compose.rt.yaml ...           # SCHED_FIFO for the slave
#
# Needs Docker Engine >= 20.10 and Compose v2 (tested: v2.40.3) or docker-compose 1.29.2. So that
# both read it, this file uses no top-level `name:` (pass -p; the default project name is the
# folder's) and no `healthcheck.start_interval` (Compose v2 refuses it on Engines < 25).
#
# Every ${CATHLAB_*} below has a default and is listed in docs/DEPLOY.md. Published ports bind
# ${CATHLAB_BIND:-127.0.0.1}: nothing is reachable from another host unless you say so.

# One image for every node; only the router builds it (the others start after the router).
x-build: &build
  context: .
  network: ${CATHLAB_BUILD_NETWORK:-default}
  args:
    BASE_IMAGE: ${CATHLAB_BASE_IMAGE:-python:3.11-slim}
    TORCH_FIND_LINKS: ${CATHLAB_TORCH_FIND_LINKS:-}

x-node: &node
  image: cathlab:local
  init: true            # a real PID 1: signals reach cathlab, zombies are reaped
  volumes:
    - recordings:/data/recordings

# A check every 5 s; during start_period failures do not count, the first success is "healthy".
# Each test is the node's own sign of life (cathlab/health.py), not the router's reachability.
x-health: &health
  interval: 5s
  timeout: 10s
  retries: 3
  start_period: 120s

services:
  router:
    <<: *node
    build:
      <<: *build
      target: cathlab
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_ROUTER_PORT:-7447}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "cathlab.health", "router", "--connect", "tcp/127.0.0.1:7447"]
    restart: unless-stopped

  slave:
    <<: *node
    command: ["slave", "${CATHLAB_SCENARIO:-paper}", "--connect", "tcp/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}",
              "--delay-ms", "${CATHLAB_DELAY_MS:-100}", "--jitter-ms", "${CATHLAB_JITTER_MS:-10}",
              "--loss", "${CATHLAB_LOSS:-0}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    depends_on:
      router:
        condition: service_healthy
      viewer:
        condition: service_healthy   # so the live stream has somewhere to go from the start
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "cathlab.health", "slave", "--connect", "tcp/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]
    restart: on-failure

  tuner:
    <<: *node
    # --tuner drl runs the shipped policies/paper-drl.pt unless you add --policy FILE.
    command: ["tuner", "${CATHLAB_SCENARIO:-paper}", "--connect", "tcp/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}", "--tuner", "${CATHLAB_TUNER:-fixed}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    depends_on:
      router:
        condition: service_healthy
      viewer:
        condition: service_healthy
      slave:
        condition: service_started
    healthcheck:
      <<: *health
      start_period: 900s   # zn and optimal tune first (optimal: minutes) and only then go live
      test: ["CMD", "python", "-m", "cathlab.health", "tuner", "--connect", "tcp/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]
    restart: on-failure

  master:
    <<: *node
    command: ["master", "${CATHLAB_SCENARIO:-paper}", "--connect", "tcp/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}", "--duration", "${CATHLAB_DURATION:-20}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    depends_on:
      router:
        condition: service_healthy
      viewer:
        condition: service_healthy
      slave:
        condition: service_healthy   # the run starts on a slave that is really running ...
      tuner:
        condition: service_healthy   # ... with the tuner's gains already live
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "cathlab.health", "master", "--connect", "tcp/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]
    restart: "no"       # it ends after CATHLAB_DURATION and prints the run's metrics (JSON)

  viewer:
    # A slim image: the Rerun binary on the base image, no SDK, no torch.
    image: cathlab:viewer
    build:
      <<: *build
      target: viewer
    init: true
    entrypoint: ["rerun"]
    volumes:
      - recordings:/data/recordings
    # Inside its container the viewer listens on every interface; the host side binds
    # CATHLAB_BIND (127.0.0.1). Open the URL in docs/DEPLOY.md (gRPC for the SDKs: port 9876).
    command: ["--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
    ports:
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_WEB_PORT:-9090}:9090"
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_GRPC_PORT:-9876}:9876"
    healthcheck:
      <<: *health
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9090/', timeout=2)"]
    restart: unless-stopped

volumes:
  recordings: {}
