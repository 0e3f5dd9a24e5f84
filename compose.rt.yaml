# Real-time scheduling for the slave, an override of compose.yaml (docs/DEPLOY.md):
#
#   docker compose -p cathlab -f compose.yaml -f compose.rt.yaml up --build --exit-code-from master
#
# `ulimits: rtprio: 50` lets the slave's non-root user put its 1 kHz control loop under
# SCHED_FIFO 50 (`cathlab slave --rt-priority`, default 50). Not in compose.yaml because a
# container runtime that cannot set the rtprio limit refuses to start the container at all
# ("error setting rlimit type 14: operation not permitted"). Without this file the slave asks
# anyway, and where it is refused it warns and runs with normal scheduling: its JSON summary's
# `scheduling` field says which it got.

services:
  slave:
    ulimits:
      rtprio: 50
