# cathlab images, from one file (docs/DEPLOY.md):
#   docker build -t cathlab:local .                          every node: router, slave, master, tuner
#   docker build --target viewer -t cathlab:viewer .         the Rerun web viewer alone (slim)
#   docker run --rm --init cathlab:local                     runs `cathlab demo` in one container
# CPU only. Written for the classic builder of Docker Engine 20.10 as well as BuildKit (no
# frontend image to pull, no RUN mounts), so it builds where no image registry is reachable.

# Any image with python3 (>= 3.11, with its venv module) on PATH. The tests build from a local
# Debian base made with debootstrap (see .ci/run).
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS python
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MPLCONFIGDIR=/tmp/matplotlib \
    MUJOCO_GL=disable
# Nothing in a container renders (MUJOCO_GL=disable): no GL libraries needed.
# /data/recordings is world-writable (sticky) so the container can run as any host uid
# (compose.secure.yaml's `user:`, needed to read 0600 keys); the default user is uid 1000.
RUN python3 -m venv /opt/venv \
 && useradd --uid 1000 --user-group --create-home --shell /usr/sbin/nologin cathlab \
 && mkdir -p /data/recordings \
 && chmod 1777 /data /data/recordings
COPY constraints.txt /opt/constraints.txt
WORKDIR /data

# -- the viewer: the Rerun binary and nothing else (no SDK, no torch) ---------------------
FROM python AS viewer
RUN pip install --no-deps -c /opt/constraints.txt --target /tmp/rerun rerun-sdk \
 && mv /tmp/rerun/rerun_cli/rerun /usr/local/bin/rerun \
 && rm -rf /tmp/rerun \
 && rerun --version
USER cathlab
VOLUME ["/data/recordings"]
EXPOSE 9090 9876
ENTRYPOINT ["rerun"]
CMD ["--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]

# -- the nodes (the default target) --------------------------------------------------------
FROM viewer AS cathlab
USER root
WORKDIR /opt/cathlab

# 1. torch, the CPU build, first: an unpinned torch would pull a multi-GB CUDA build. From the
#    PyTorch CPU index, or, where that is unreachable, from a folder of wheels given as a URL
#    pip can read (--build-arg TORCH_FIND_LINKS=http://127.0.0.1:8000/ with a host folder served
#    by `python3 -m http.server`, and --network host; see docs/DEPLOY.md).
ARG TORCH_FIND_LINKS=
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN if [ -n "$TORCH_FIND_LINKS" ]; then \
      pip install -c /opt/constraints.txt --find-links "$TORCH_FIND_LINKS" "torch==2.13.0+cpu"; \
    else \
      pip install torch==2.13.0 --index-url "$TORCH_INDEX_URL"; \
    fi

# 2. The other dependencies, pinned by constraints.txt (a layer that survives code changes).
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
 && pip install -c /opt/constraints.txt -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt \
 && ln -sf /usr/local/bin/rerun "$(python -c 'import os, rerun_cli; print(os.path.dirname(rerun_cli.__file__))')/rerun"
# (the last line keeps one copy of the 290 MB viewer binary, shared with the viewer image)

# 3. The project itself (editable: the shipped scenarios/ and policies/ stay beside the code).
COPY . .
RUN pip install --no-deps -c /opt/constraints.txt -e . \
 && cathlab --help > /dev/null

USER cathlab
WORKDIR /data

# Router 7447 (Zenoh).
EXPOSE 7447
ENTRYPOINT ["cathlab"]
CMD ["demo"]
