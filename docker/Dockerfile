# The lab in a container: the same set-up path as a bare machine (./swarm setup).
# Build from the repository root:  docker build -f docker/Dockerfile -t swarm-lab .
FROM python:3.11.11-slim-bookworm

# A C/C++ toolchain for the colcon build of msgs/ (the ROS 2 wheels are binary).
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential=12.9 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /lab
# Dependencies first, so that a code change does not redo the slow part.
COPY swarm pyproject.toml ./
COPY requirements/ requirements/
COPY swarmlab/__init__.py swarmlab/toolchain.py swarmlab/
COPY msgs/ msgs/
RUN ./swarm setup

COPY . .
# Discovery crosses the containers' network: no localhost-only range here.
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
ENTRYPOINT ["./swarm"]
CMD ["--help"]
