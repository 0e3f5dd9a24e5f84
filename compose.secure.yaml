# The secure profile, an override of compose.yaml (docs/DEPLOY.md, "Secure profile"):
#
#   export CATHLAB_UID=$(id -u) CATHLAB_GID=$(id -g)   # the containers run as you: they read your 0600 keys
#   cathlab certs certs/       # once, on the host: CA, certificates, passwords (keys 0600)
#   docker compose -p cathlab -f compose.yaml -f compose.secure.yaml up --build --exit-code-from master
#
# Zenoh TLS (mutual: every node shows a client certificate of the local CA) between every node
# and the router, user/password authentication, and the router's access-control rules: each
# role may put only under cathlab/<domain>/<role>/**, so only the master's user may publish
# setpoints and only the tuner's user gains. Each container mounts only its own folder of
# ${CATHLAB_CERTS:-./certs} (read-only); the CA key is never mounted. The healthchecks connect
# with the same credentials as their node (the router's with its own `router` user, which the
# access-control rules give nothing). An override file rather than a profile: a profile can
# only add or drop services, not change the existing ones.

x-user: &user "${CATHLAB_UID:-1000}:${CATHLAB_GID:-1000}"

x-tls-env: &tls-env
  CATHLAB_TLS_CA: /run/cathlab/certs/ca.pem
  CATHLAB_TLS_CERT: /run/cathlab/certs/cert.pem
  CATHLAB_TLS_KEY: /run/cathlab/certs/key.pem
  CATHLAB_PASSWORD_FILE: /run/cathlab/certs/password

services:
  router:
    command: ["router", "--listen", "tls/0.0.0.0:7447", "--secure", "/run/cathlab/certs"]
    user: *user
    environment:
      <<: *tls-env
      CATHLAB_USER: router
    volumes:
      - ${CATHLAB_CERTS:-./certs}/router:/run/cathlab/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "cathlab.health", "router", "--connect", "tls/127.0.0.1:7447"]

  slave:
    command: ["slave", "${CATHLAB_SCENARIO:-paper}", "--connect", "tls/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}",
              "--delay-ms", "${CATHLAB_DELAY_MS:-100}", "--jitter-ms", "${CATHLAB_JITTER_MS:-10}",
              "--loss", "${CATHLAB_LOSS:-0}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    environment:
      <<: *tls-env
      CATHLAB_USER: slave
    user: *user
    volumes:
      - ${CATHLAB_CERTS:-./certs}/slave:/run/cathlab/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "cathlab.health", "slave", "--connect", "tls/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]

  tuner:
    command: ["tuner", "${CATHLAB_SCENARIO:-paper}", "--connect", "tls/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}", "--tuner", "${CATHLAB_TUNER:-fixed}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    environment:
      <<: *tls-env
      CATHLAB_USER: tuner
    user: *user
    volumes:
      - ${CATHLAB_CERTS:-./certs}/tuner:/run/cathlab/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "cathlab.health", "tuner", "--connect", "tls/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]

  master:
    command: ["master", "${CATHLAB_SCENARIO:-paper}", "--connect", "tls/router:7447",
              "--domain", "${CATHLAB_DOMAIN:-cathlab}", "--duration", "${CATHLAB_DURATION:-20}",
              "--record", "/data/recordings/${CATHLAB_RUN:-cathlab}.rrd",
              "--recording-id", "${CATHLAB_RUN:-cathlab}", "--viewer", "rerun+http://viewer:9876/proxy"]
    environment:
      <<: *tls-env
      CATHLAB_USER: master
    user: *user
    volumes:
      - ${CATHLAB_CERTS:-./certs}/master:/run/cathlab/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "cathlab.health", "master", "--connect", "tls/router:7447",
             "--domain", "${CATHLAB_DOMAIN:-cathlab}"]
