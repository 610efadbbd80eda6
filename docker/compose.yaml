# One run of the lab in three containers, as on three hosts (README, "Docker"): the world part
# (world, recorder, monitor: the run's bag and result.json) and two agents parts, robots 0-1
# and 2-3, on one ROS domain. A short lockstep PSO run with a fixed seed: its numbers are those
# of the same command with --part all on one host, to the bit.
#   docker build -f docker/Dockerfile -t swarm-lab .      # or: docker compose ... build
#   docker compose -f docker/compose.yaml up              # Compose v1: docker-compose -f ...
# Every part writes its run folder into the volume `runs` (/lab/runs/compose/...): copy it out
# with docker cp (README), and `down -v` before running again (a run folder must be new).
# Discovery: Fast DDS multicasts (SUBNET) on the network `swarm`; ROS_STATIC_PEERS names the
# three services as well, so that the parts find each other where multicast does not pass.
x-lab: &lab
  image: ${SWARM_IMAGE:-swarm-lab}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      BASE: ${SWARM_BASE:-python:3.11-slim-bookworm}
  networks: [swarm]
  volumes:
    - runs:/lab/runs
  environment:
    ROS_STATIC_PEERS: "world;agents01;agents23"

services:
  world:
    <<: *lab
    command: ["run", "--algorithm", "pso", "--robots", "4", "--particles", "4",
              "--iterations", "2", "--final-evaluations", "1", "--evaluation-steps", "100",
              "--seed", "11", "--domain", "42", "--quiet",
              "--part", "world", "--out", "runs/compose/world"]
  agents01:
    <<: *lab
    depends_on: [world]
    command: ["run", "--algorithm", "pso", "--robots", "4", "--particles", "4",
              "--iterations", "2", "--final-evaluations", "1", "--evaluation-steps", "100",
              "--seed", "11", "--domain", "42", "--quiet",
              "--part", "agents", "--robot-ids", "0,1", "--out", "runs/compose/agents01"]
  agents23:
    <<: *lab
    depends_on: [world]
    command: ["run", "--algorithm", "pso", "--robots", "4", "--particles", "4",
              "--iterations", "2", "--final-evaluations", "1", "--evaluation-steps", "100",
              "--seed", "11", "--domain", "42", "--quiet",
              "--part", "agents", "--robot-ids", "2,3", "--out", "runs/compose/agents23"]

networks:
  swarm: {}

volumes:
  runs: {}
