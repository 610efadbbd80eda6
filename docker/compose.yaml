# One world and four agents, each its own container, on one network.
#   docker compose -f docker/compose.yaml up --build
# Every service runs the same image; ROS 2 discovery (Fast DDS multicast) finds the peers.
x-lab: &lab
  image: swarm-lab
  build:
    context: ..
    dockerfile: docker/Dockerfile
  networks: [swarm]
  environment: &env
    ROS_DOMAIN_ID: "17"
    ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET

services:
  world:
    <<: *lab
    command: ["exec", "python", "-m", "sim_server", "--robots", "4", "--clock", "lockstep",
              "--seed", "7"]
  agent_0:
    <<: *lab
    depends_on: [world]
    command: ["exec", "python", "-m", "robot_agent", "--robot", "0", "--robots", "4",
              "--algorithm", "pso", "--control", "cc", "--seed", "7"]
  agent_1:
    <<: *lab
    depends_on: [world]
    command: ["exec", "python", "-m", "robot_agent", "--robot", "1", "--robots", "4",
              "--algorithm", "pso", "--control", "cc", "--seed", "7"]
  agent_2:
    <<: *lab
    depends_on: [world]
    command: ["exec", "python", "-m", "robot_agent", "--robot", "2", "--robots", "4",
              "--algorithm", "pso", "--control", "cc", "--seed", "7"]
  agent_3:
    <<: *lab
    depends_on: [world]
    command: ["exec", "python", "-m", "robot_agent", "--robot", "3", "--robots", "4",
              "--algorithm", "pso", "--control", "cc", "--seed", "7"]

networks:
  swarm: {}
