"""The container files: the Dockerfile lints clean, the compose file matches the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from robot_agent.main import parse_settings as parse_agent
from sim_server.main import parse_settings as parse_world

ROOT = Path(__file__).resolve().parent.parent
HADOLINT = Path(sys.executable).parent / "hadolint"


def test_dockerfile_lints_clean() -> None:
    out = subprocess.run([str(HADOLINT), str(ROOT / "docker" / "Dockerfile")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_dockerfile_sets_up_like_a_bare_machine() -> None:
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert "RUN ./swarm setup" in text
    assert text.startswith("#") and "FROM python:3.11" in text


def _node_args(command: list[str], module: str) -> list[str]:
    assert command[:4] == ["exec", "python", "-m", module], command
    return command[4:]


def test_compose_runs_one_world_and_an_agent_per_robot() -> None:
    doc = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = doc["services"]
    world, _, _ = parse_world(_node_args(services["world"]["command"], "sim_server"))
    agents = {k: v for k, v in services.items() if k.startswith("agent_")}
    assert sorted(agents) == [f"agent_{i}" for i in range(world.robots)]
    domains = {s["environment"]["ROS_DOMAIN_ID"] for s in services.values()}
    assert len(domains) == 1  # one ROS domain for the whole system
    seeds = {parse_world(_node_args(services["world"]["command"], "sim_server"))[1].seed}
    for name, service in agents.items():
        agent, _ = parse_agent(_node_args(service["command"], "robot_agent"))
        assert name == f"agent_{agent.robot}"
        assert agent.robots == world.robots
        seeds.add(agent.seed)
        assert "world" in service["depends_on"]
        assert service["environment"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert len(seeds) == 1
    assert set(doc["networks"]) == {"swarm"}
