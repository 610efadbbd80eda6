"""Every setting is a declared ROS parameter, and ROS tools get answers mid-run.

The parameter services (list, get, describe, get_types, set) and `~/get_type_description`
are served by the nodes' lean wait (`swarm_ros.waiter.Waiter`) in lockstep and in real time;
`-p` and params files (`/**`, the node's name) reach the settings through rcl.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from swarm_msgs.msg import ProximityScan
from type_description_interfaces.srv import GetTypeDescription

from robot_agent import main as agent_main
from robot_agent.core.pso import PsoParams
from robot_agent.core.qnet import QNetParams
from robot_agent.core.qtable import QTableParams
from robot_agent.settings import AgentConfig
from sim_server import main as world_main
from sim_server.settings import ServerConfig
from sim_server.world.config import WorldConfig
from swarm_common.params import field_specs
from swarm_ros.parameters import READ_ONLY, descriptor
from swarm_ros.topics import QOS, QOS_LIVE

pytestmark = pytest.mark.ros

CONFIGS = (WorldConfig, ServerConfig, AgentConfig, PsoParams, QTableParams, QNetParams)
ANSWER = 5.0  # s: every request must be answered this fast, mid-run
# s: the first answer from a node, which also waits for DDS to match the node's reply writer
# with the client's reply reader: an agent in the middle of its start-up on a loaded machine
# (CI: the Docker test's build beside three workers) answered none of 5 requests in 5 s.
FIRST_ANSWER = 30.0
WORLD = "/world_server"
AGENT = "/robot_0/agent"


# --- helpers ---------------------------------------------------------------------------------
def _answer(probe, send: Callable[[], Any], what: str) -> Any:
    """The answer to `send()`'s request within ANSWER s (asked again each second: a request
    written before DDS matched the client with the service reaches no one; `swarm_ros.ask`)."""
    return probe.ask(send, ANSWER, what)


def _get(probe, client: AsyncParameterClient, *names: str) -> list[Any]:
    values = _answer(probe, lambda: client.get_parameters(list(names)), f"get {names}").values
    assert len(values) == len(names)
    python = [parameter_value_to_python(v) for v in values]
    return [v.tolist() if hasattr(v, "tolist") else v for v in python]


def _set(probe, client: AsyncParameterClient, name: str, value: Any) -> Any:
    result = _answer(probe, lambda: client.set_parameters([Parameter(name, value=value)]),
                     f"set {name}")
    return result.results[0]


def _count_grows(probe, box: list[Any], by: int, what: str) -> Callable[[], None]:
    """A check that `box` grew by `by` more items since it was made (the node kept going)."""
    start = len(box)
    return lambda: probe.spin_until(lambda: len(box) >= start + by, 30, what)


def _check_services(probe, node: str, some: dict[str, Any]) -> AsyncParameterClient:
    """list / get / describe / get_types on `node` are answered and agree with `some`."""
    client = probe.parameter_client(node)
    names = probe.ask(client.list_parameters, FIRST_ANSWER, f"list {node}").result.names
    assert set(some) <= set(names)
    assert _get(probe, client, *some) == list(some.values())
    descriptors = _answer(probe, lambda: client.describe_parameters(list(some)),
                          f"describe {node}").descriptors
    assert [d.name for d in descriptors] == list(some)
    types = _answer(probe, lambda: client.get_parameter_types(list(some)),
                    f"types {node}").types
    assert all(t != ParameterType.PARAMETER_NOT_SET for t in types)
    return client


def _type_description(probe, node: str, topic: str, type_name: str) -> None:
    client = probe.node.create_client(GetTypeDescription, f"{node}/get_type_description")
    probe.spin_until(client.service_is_ready, 30, f"{node}/get_type_description")
    infos: list[Any] = []

    def published() -> bool:
        infos[:] = probe.node.get_publishers_info_by_topic(topic)
        return bool(infos)

    probe.spin_until(published, 30, f"a publisher of {topic}")
    request = GetTypeDescription.Request(type_name=type_name,
                                         type_hash=str(infos[0].topic_type_hash),
                                         include_type_sources=False)
    response = _answer(probe, lambda: client.call_async(request), f"{node}'s type description")
    assert response.successful, response.failure_reason
    assert response.type_description.type_description.type_name == type_name


def _wait_exit(member, timeout: float = 60) -> tuple[int, list[str]]:
    _, err = member.popen.communicate(timeout=timeout)
    lines = [ln for ln in err.decode().splitlines()
             if ln.strip() and not ln.startswith("pybullet build time")]
    return member.popen.returncode, lines


def _params_file(path: Path, sections: dict[str, dict[str, Any]]) -> str:
    path.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in sections.items()}))
    return str(path)


# --- what is declared ------------------------------------------------------------------------
def test_every_setting_has_a_description() -> None:
    missing = [f"{c.__name__}.{s.name}" for c in CONFIGS for s in field_specs(c)
               if not s.description]
    assert not missing, (f"settings without a description (add a comment on the field's line "
                         f"or above it): {', '.join(missing)}")


def test_descriptors_follow_the_dataclasses() -> None:
    specs = {s.name: s for s in field_specs(ServerConfig)}
    timeout = descriptor(specs["command_timeout"], read_only=False)
    assert timeout.type == ParameterType.PARAMETER_DOUBLE and not timeout.read_only
    assert (timeout.floating_point_range[0].from_value,
            timeout.floating_point_range[0].to_value) == (0.0, 3600.0)
    assert "(0.0, 3600.0]" in timeout.additional_constraints
    clock = descriptor(specs["clock"], read_only=True)
    assert clock.type == ParameterType.PARAMETER_STRING and clock.read_only
    assert "'lockstep', 'realtime'" in clock.additional_constraints
    assert READ_ONLY in clock.additional_constraints
    poses = descriptor(specs["initial_poses"], read_only=True)
    assert poses.type == ParameterType.PARAMETER_DOUBLE_ARRAY
    every = descriptor(specs["poses_every"], read_only=False)
    assert (every.integer_range[0].from_value, every.integer_range[0].to_value) == (0, 10**9)
    # A field without a description or a range is declared all the same.
    extra = dataclasses.make_dataclass("Extra", [("x", int, dataclasses.field(default=1))],
                                       frozen=True)
    (spec,) = field_specs(extra)
    assert spec.description == "" and descriptor(spec, read_only=True).integer_range == []
    for cls in CONFIGS:  # every annotation maps to a ROS type
        for s in field_specs(cls):
            assert descriptor(s, read_only=True).type != ParameterType.PARAMETER_NOT_SET, s.name
            assert typing.get_origin(s.hint) in (None, typing.Literal, tuple), s.name


def test_describe_params_prints_a_table(capsys) -> None:
    assert world_main.main(["--describe-params"]) == 0
    world = capsys.readouterr().out
    assert "| `command_timeout` | world_server | double | `2.0` | (0.0, 3600.0] | yes |" in world
    assert "| `seed` | world_server | integer | `0` |" in world
    assert agent_main.main(["--describe-params"]) == 0
    agent = capsys.readouterr().out
    assert "| `neighbour_timeout` | agent | double |" in agent and "| yes |" in agent
    assert "| `gamma` | agent (qlearn-table) | double | `0.5` |" in agent


# --- a running system ------------------------------------------------------------------------
def test_tools_get_answers_mid_run_in_lockstep(processes, probe) -> None:
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "3",
                              "--set", "max_steps=1000000"])
    scans = probe.collect(ProximityScan, "/robot_0/proximity", QOS)
    processes.spawn("agent", ["robot_agent", "--robot", "0", "--robots", "1",
                              "--algorithm", "qlearn-table", "--seed", "3", "--episodes", "1000",
                              "--ros-args", "-p", "gamma:=0.9", "-p", "alpha_min:=0.25"])
    probe.spin_until(lambda: len(scans) > 20, 60, "lockstep stepping")
    stepping = _count_grows(probe, scans, 50, "more lockstep steps")

    world = _check_services(probe, WORLD, {"command_timeout": 2.0, "clock": "lockstep",
                                           "seed": 3, "initial_poses": []})
    agent = _check_services(probe, AGENT, {"gamma": 0.9, "alpha_min": 0.25,
                                           "algorithm": "qlearn-table", "robot": 0})
    _type_description(probe, WORLD, "/robot_0/proximity", "swarm_msgs/msg/ProximityScan")
    _type_description(probe, AGENT, "/robot_0/wheels", "swarm_msgs/msg/WheelSpeeds")

    # Live settings change; read-only and invalid ones are refused with a reason.
    assert _set(probe, world, "command_timeout", 1.5).successful
    assert _get(probe, world, "command_timeout") == [1.5]
    refused = _set(probe, world, "seed", 4)
    assert not refused.successful and "read-only" in refused.reason
    bad = _set(probe, world, "command_timeout", 0.0)
    assert not bad.successful and "command_timeout = 0.0" in bad.reason
    assert _get(probe, world, "command_timeout") == [1.5]
    assert _set(probe, agent, "neighbour_timeout", 3.0).successful
    assert _get(probe, agent, "neighbour_timeout") == [3.0]
    refused = _set(probe, agent, "gamma", 0.8)
    assert not refused.successful and "read-only" in refused.reason
    stepping()  # the lockstep run went on through all of it


def test_tools_get_answers_in_realtime_and_poses_every_is_live(processes, probe) -> None:
    processes.spawn("world", ["sim_server", "--robots", "1", "--clock", "realtime",
                              "--ros-args", "-p", "poses_every:=0"])
    poses = probe.collect(PoseArray, "/world/poses", QOS_LIVE)
    clock = probe.collect(Clock, "/clock", QOS_LIVE)
    processes.spawn("agent", ["robot_agent.scripted", "--robot", "0", "--left", "0.2",
                              "--right", "0.2"])
    probe.spin_until(lambda: len(clock) > 5, 60, "the real-time world")
    world = _check_services(probe, WORLD, {"poses_every": 0, "clock": "realtime",
                                           "command_expiry": 0.5})
    _type_description(probe, WORLD, "/world/poses", "geometry_msgs/msg/PoseArray")
    _count_grows(probe, clock, 30, "1 s of clock")()
    assert poses == []  # -p poses_every:=0 reached the world
    assert _set(probe, world, "command_expiry", 0.25).successful
    assert _set(probe, world, "poses_every", 2).successful
    probe.spin_until(lambda: len(poses) > 5, 10, "poses after poses_every:=2")
    assert _get(probe, world, "poses_every", "command_expiry") == [2, 0.25]


def test_params_files_reach_the_world_and_agents(processes, probe, tmp_path) -> None:
    ours = _params_file(tmp_path / "ours.yaml", {
        "/**": {"command_timeout": 1.25, "startup_timeout": 60.0},
        "world_server": {"poses_every": 3}})
    ros = _params_file(tmp_path / "ros.yaml", {"/world_server": {"command_expiry": 0.75}})
    agents = _params_file(tmp_path / "agents.yaml", {"/**": {"inertia": 0.7,
                                                             "neighbour_timeout": 4.0}})
    scans = probe.collect(ProximityScan, "/robot_0/proximity", QOS)
    processes.spawn("world", ["sim_server", "--robots", "1", "--params-file", ours,
                              "--set", "poses_every=5", "--ros-args", "--params-file", ros,
                              "-p", "startup_timeout:=90.0"])
    processes.spawn("agent", ["robot_agent", "--robot", "0", "--robots", "1",
                              "--params-file", agents])
    # Mid-run, as ANSWER says: a node in its start-up (the rival probe, up to 10 s on a
    # loaded machine) has parameter services that are found but not yet served.
    probe.spin_until(lambda: len(scans) > 5, 60, "lockstep stepping")
    _check_services(probe, WORLD, {
        "command_timeout": 1.25,  # /** section
        "poses_every": 3,  # the node's own section wins over --set
        "command_expiry": 0.75,  # /world_server section of a --ros-args --params-file
        "startup_timeout": 90.0})  # -p after the file
    _check_services(probe, AGENT, {"inertia": 0.7, "neighbour_timeout": 4.0})


@pytest.mark.parametrize(("module", "argv", "named"), [
    ("sim_server", ["--robots", "1", "--ros-args", "-p", "no_such_setting:=1"],
     "unknown setting(s) no_such_setting"),
    ("sim_server", ["--robots", "1", "--ros-args", "-p", "command_timeout:=-3.0"],
     "ServerConfig.command_timeout = -3.0"),
    ("robot_agent", ["--robot", "0", "--robots", "1", "--ros-args", "-p", "gamma:=0.9"],
     "unknown setting(s) gamma"),  # a Q-learning setting given to a PSO agent
    ("robot_agent", ["--robot", "1", "--robots", "2", "--ros-args", "-p", "robot:=0"],
     "drives robot 1"),
])
def test_bad_parameters_are_refused_at_start(processes, module, argv, named) -> None:
    member = processes.spawn(module, [module, *argv], capture=True)
    code, lines = _wait_exit(member)
    assert code == 2
    assert len(lines) == 1 and named in lines[0], lines
    assert lines[0].startswith(f"{module}: ")


def test_a_missing_params_file_is_refused_at_start(processes, tmp_path) -> None:
    member = processes.spawn("world", ["sim_server", "--params-file",
                                       str(tmp_path / "none.yaml")], capture=True)
    code, lines = _wait_exit(member)
    assert code == 2 and len(lines) == 1 and "does not exist" in lines[0], lines


def test_the_parameters_page_is_current(capsys) -> None:
    """docs/parameters.md is what the nodes print (regenerate it as the page says)."""
    page = (Path(__file__).resolve().parents[2] / "docs" / "parameters.md").read_text()
    for module in (world_main, agent_main):
        assert module.main(["--describe-params"]) == 0
        table = capsys.readouterr().out
        assert table.strip() in page, f"docs/parameters.md lacks {module.__name__}'s table"
