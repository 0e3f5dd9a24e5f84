# cathlab with Docker Compose: a Zenoh router, the slave, the tuner, the master and a Rerun web
# viewer, each in its own container on one bridge network. See docs/DEPLOY.md.
#
#   docker compose up --build --exit-code-from master     # the demo; stops when the master ends
#   CATHLAB_DELAY_MS=300 CATHLAB_TUNER=zn docker compose up --exit-code-from master
#   docker compose -f compose.yaml -f compose.secure.yaml up ...   # TLS + passwords + ACL
#
# Every ${CATHLAB_*} below has a default and is listed in docs/DEPLOY.md. Published ports bind
# ${CATHLAB_BIND:-127.0.0.1}: nothing is reachable from another host unless you say so.

name: cathlab

x-node: &node
  image: cathlab:local
  build:
    context: .
    args:
      UID: ${CATHLAB_UID:-1000}
      GID: ${CATHLAB_GID:-1000}
  init: true            # a real PID 1: signals reach cathlab, zombies are reaped
  volumes:
    - recordings:/data/recordings

# A node is healthy when it reaches the router (the nodes have no port of their own).
x-reaches-router: &reaches-router
  test: ["CMD", "python", "-c", "import socket; socket.create_connection(('router', 7447), 2).close()"]
  interval: 30s
  timeout: 5s
  retries: 3
  start_period: 30s
  start_interval: 1s

services:
  router:
    <<: *node
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_ROUTER_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 30s
      start_interval: 1s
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
    healthcheck: *reaches-router
    restart: on-failure
    ulimits:
      rtprio: 50         # lets the non-root user run the control loop under SCHED_FIFO 50

  tuner:
    <<: *node
    command: ["tuner", "${CATHLAB_SCENARIO:-paper}", "--connect", "tcp/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}", "--tuner", "${CATHLAB_TUNER:-fixed}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    depends_on:
      router:
        condition: service_healthy
      viewer:
        condition: service_healthy   # so the live stream has somewhere to go from the start
      slave:
        condition: service_started
    healthcheck: *reaches-router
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
        condition: service_healthy   # so the live stream has somewhere to go from the start
      slave:
        condition: service_started
      tuner:
        condition: service_started
    healthcheck: *reaches-router
    restart: "no"       # it ends after CATHLAB_DURATION and prints the run's metrics (JSON)

  viewer:
    <<: *node
    entrypoint: ["rerun"]
    # Inside its container the viewer listens on every interface; the host side binds
    # CATHLAB_BIND (127.0.0.1). Open http://127.0.0.1:9090 (gRPC for the SDKs: port 9876).
    command: ["--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
    ports:
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_WEB_PORT:-9090}:9090"
      - "${CATHLAB_BIND:-127.0.0.1}:${CATHLAB_GRPC_PORT:-9876}:9876"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9090/', timeout=2)"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 30s
      start_interval: 1s
    restart: unless-stopped

volumes:
  recordings: {}
