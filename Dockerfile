# cathlab image: every node (router, slave, master, tuner) and the Rerun web viewer.
#   docker build -t cathlab:local .          (or: docker compose build)
#   docker run --rm --init cathlab:local      runs `cathlab demo` (all four processes in one container)
# See docs/DEPLOY.md. CPU only: the torch wheel comes from the PyTorch CPU index.
FROM python:3.11-slim

# The image user's uid/gid: make them the host user's (`--build-arg UID=$(id -u)`, or
# CATHLAB_UID with compose) so that the 0600 keys of `cathlab certs` are readable when mounted.
ARG UID=1000
ARG GID=1000

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl

# Headless MuJoCo rendering through Mesa's EGL (no X server, no GPU).
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 \
 && rm -rf /var/lib/apt/lists/*

RUN groupadd --gid "${GID}" cathlab \
 && useradd --uid "${UID}" --gid "${GID}" --create-home --shell /usr/sbin/nologin cathlab \
 && mkdir -p /data/recordings \
 && chown -R cathlab:cathlab /data

WORKDIR /opt/cathlab

# 1. torch, the CPU build, first: an unpinned torch would pull a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

# 2. The other dependencies, pinned by constraints.txt (a layer that survives code changes).
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
 && pip install -c constraints.txt -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

# 3. The project itself (editable: the shipped scenarios/ and policies/ stay beside the code).
COPY . .
RUN pip install --no-deps -c constraints.txt -e . \
 && cathlab --help > /dev/null

USER cathlab
WORKDIR /data
VOLUME ["/data/recordings"]

# Router 7447 (Zenoh), viewer 9090 (web) and 9876 (gRPC).
EXPOSE 7447 9090 9876

ENTRYPOINT ["cathlab"]
CMD ["demo"]
