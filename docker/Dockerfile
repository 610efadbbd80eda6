# The lab in a container, set up as on a bare machine (./swarm setup), in two stages: `build`
# has the compiler and runs the set-up; the image itself gets the venv and the message build
# only, and runs as the user `lab`. Build from the repository root (.dockerignore keeps the
# host's .venv, ros2_ws builds, runs/ and .git out of the context):
#   docker build -f docker/Dockerfile -t swarm-lab .
# BASE: Debian bookworm with Python 3.11 (python3 and its venv module). Where Docker Hub cannot
# be reached, make one from Debian's own packages and build on it (README, "Docker"):
#   docker/base-from-debian.sh && docker build -f docker/Dockerfile \
#       --build-arg BASE=swarm-lab-base:bookworm -t swarm-lab .
ARG BASE=python:3.11-slim-bookworm

FROM ${BASE} AS build
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# A C/C++ toolchain for the colcon build of msgs/ (the ROS 2 wheels are binary), and Python's
# headers where the base has none (Debian's python3), at the installed Python's own version
# so that this stage's Python stays the image's (the venv's stamp names its version).
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential=12.9 \
    && inc="$(python3 -c 'import sysconfig; print(sysconfig.get_paths()["include"])')" \
    && if [ ! -e "$inc/Python.h" ]; then \
         apt-get install -y --no-install-recommends \
           "python3.11-dev=$(dpkg-query -W -f='${Version}' python3.11)"; \
       fi \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /lab
# Dependencies first, so that a code change does not redo the slow part.
COPY swarm pyproject.toml ./
COPY requirements/ requirements/
COPY swarmlab/__init__.py swarmlab/toolchain.py swarmlab/
COPY msgs/ msgs/
RUN PIP_NO_CACHE_DIR=1 ./swarm setup && rm -rf ros2_ws/build ros2_ws/log ros2_ws/build.log
# Debug sections out of the few compiled modules that ship them (pybullet's: 130 MB); their
# symbols stay, and the auditwheel-patched libraries (*.libs/) are left as they are.
RUN find .venv -name '*.so*' -type f ! -path '*.libs/*' -print0 \
    | while IFS= read -r -d '' f; do \
        if readelf -S "$f" 2>/dev/null | grep -q '[.]debug_info'; then \
          strip --strip-debug "$f"; \
        fi; \
      done

FROM ${BASE}
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ARG UID=1000
RUN useradd --create-home --uid "${UID}" --shell /bin/bash lab \
    && mkdir -p /lab/runs && chown lab:lab /lab/runs
WORKDIR /lab
# The same paths as in `build`: the venv's .pth and the message build name /lab.
COPY --from=build /lab/.venv .venv
COPY --from=build /lab/ros2_ws/install ros2_ws/install
COPY . .
# `./swarm` sets up only when the set-up is not current (same Python, lock file, msgs/ and
# pyproject.toml as in `build`): check it now, so that a mismatch fails the build instead of
# starting a set-up, without a compiler, in every container. Then byte-compile the sources
# (the user cannot write /lab), and give the user the set-up's lock file (`./swarm setup`
# takes it before it finds everything current).
RUN python3 -c "import sys; sys.path.insert(0, '/lab'); from swarmlab import toolchain; \
sys.exit(0 if toolchain.is_current() else 'docker/Dockerfile: the set-up copied from the \
build stage is not current here (another Python or other sources?)')" \
    && python3 -m compileall -q -x '/(\.venv|ros2_ws)/' /lab >/dev/null \
    && touch .swarm-setup.lock && chown "${UID}" .swarm-setup.lock
USER ${UID}
# Every compiled kernel (the nodes', the batch engine's, the environments'), into the user's
# numba cache: a container's processes load them instead of each compiling what it needs
# (`./swarm repro` in a container too). ~50 s more to build the image; the compose test's
# four containers took 34 busy core-seconds instead of 38.
RUN ./swarm exec python -m swarmlab.jitwarm
# Discovery crosses the containers' network: no localhost-only range here.
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
ENTRYPOINT ["./swarm"]
CMD ["--help"]
