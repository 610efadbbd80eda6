"""What a run is: `./swarm run`'s command line, the `RunSpec` it makes, the `RunPart` of it
that this process starts, and their checks.

Every input is checked here before the first process starts, each refused with a one-line
`ConfigError` that names it as the user typed it (`--robots 0`, `--world-set KEY=VALUE`:
`RunSpec.labels`): the flags, every `--world-set` / `--agent-set` (parsed as the nodes will
parse them, `check`; one that contradicts a flag, or sets what the run itself decides, is
refused: `spec_from_args`), the settings that a node takes but that cannot work in a run
(`max_steps`, a `startup_timeout` under `MIN_STARTUP_TIMEOUT`, a `control_period` other than
the default without an evaluation length in steps: `check`), and the run folder
(`run_folder`: a path, made, empty and writable).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import hashlib
import itertools
import json
import time
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot_agent.configure import parse_settings as parse_agent_settings
from sim_server.configure import parse_settings as parse_world_settings
from sim_server.settings import ServerConfig
from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError, to_mapping
from swarm_common.params import OneLineParser, contradictions, parse_overrides, strict_int
from swarm_ros.liveliness import discovery_window
from swarmlab import toolchain
from swarmlab.procs import DOMAIN_IDS

__all__ = ["PARTS", "RunPart", "RunSpec", "add_run_arguments", "check", "default_out",
           "part_from_args", "run_folder", "run_key", "spec_from_args"]

PARTS = ("all", "world", "agents")


@dataclass(frozen=True)
class RunPart:
    """What of a run this process starts, and on which ROS domain.

    `name`: "all" (world, recorder, every agent), "world" (world, recorder, monitor; the
    agents run elsewhere) or "agents" (`robot_ids`, default every robot). `domain` None: a
    leased free domain; else that id, shared with the other parts of the run on this host.
    `discovery`: "localhost" or "subnet". `max_restarts`: restarts of dead agents in all.
    """

    name: str = "all"
    robot_ids: tuple[int, ...] | None = None
    domain: int | None = None
    discovery: str = "localhost"
    max_restarts: int = 0

    def agents(self, robots: int) -> list[int]:
        """The robots whose agents this part starts."""
        if self.name == "world":
            return []
        return list(self.robot_ids) if self.robot_ids is not None else list(range(robots))



def part_from_args(args: argparse.Namespace) -> RunPart:
    """The part of the run this host starts (`--part`, `--robot-ids`, `--domain`, ...), or
    ConfigError naming the bad combination."""
    name = getattr(args, "part", "all")
    ids_text = getattr(args, "robot_ids", None)
    domain = getattr(args, "domain", None)
    discovery = getattr(args, "discovery", None)
    max_restarts = getattr(args, "max_restarts", 0)
    if name != "all" and domain is None:
        raise ConfigError(f"--part {name} needs --domain N: the ROS domain id that every host "
                          f"of the run is given (e.g. --domain 42)")
    if domain is not None and domain not in DOMAIN_IDS:
        raise ConfigError(f"--domain {domain}: expected a ROS domain id in 0-232 (0-101 work "
                          f"with every DDS implementation)")
    if max_restarts < 0:
        raise ConfigError(f"--max-restarts {max_restarts}: expected 0 or more")
    robot_ids = None
    if ids_text is not None:
        if name != "agents":
            raise ConfigError(f"--robot-ids is for --part agents only (the agents to start on "
                              f"this host), not --part {name}")
        try:
            robot_ids = tuple(strict_int(t) for t in ids_text.split(","))  # not ' 1'
        except ValueError:
            raise ConfigError(f"--robot-ids {ids_text}: expected robot indices separated by "
                              f"commas, e.g. --robot-ids 2,3") from None
        bad = [i for i in robot_ids if not 0 <= i < args.robots]
        if bad:
            raise ConfigError(f"--robot-ids {ids_text}: robot {bad[0]} does not exist; the "
                              f"robots are 0-{args.robots - 1} (--robots {args.robots})")
        if len(set(robot_ids)) != len(robot_ids):
            raise ConfigError(f"--robot-ids {ids_text}: a robot named twice")
    if discovery is None:
        discovery = "localhost" if domain is None else "subnet"
    return RunPart(name, robot_ids, domain, discovery, max_restarts)


@dataclass
class RunSpec:
    """What to run; `world_args` / `agent_args` are the nodes' own command lines."""

    algorithm: str = "pso"
    robots: int = 4
    seed: int = 0
    world_args: list[str] = field(default_factory=list)
    agent_args: list[str] = field(default_factory=list)
    record: str | None = "all"  # "all", "learning" or None
    view: tuple[int, int] | None = None  # (page port, WebSocket port) of a live viewer
    # What the user typed for each setting, for errors: {"world" | "agent": {key: label}},
    # e.g. {"world": {"wheel_slip": "--world-set wheel_slip=2"}}, {"agent": {"particles":
    # "--particles 0"}}; without one, an error names the setting as the node would.
    labels: dict[str, dict[str, str]] = field(default_factory=dict)

    def agent_argv(self, robot: int) -> list[str]:
        return ["--robot", str(robot), "--robots", str(self.robots), "--algorithm",
                self.algorithm, "--seed", str(self.seed), *self.agent_args]

    def world_argv(self) -> list[str]:
        # The recorder of all topics reads the scans too: the world waits for it (unless
        # the world's settings say how many readers to wait for); and for any recorder to
        # say it records, so that no agent's Evaluations can come and go before it.
        own = {a.removeprefix("--set=").partition("=")[0].strip() for a in self.world_args}
        extra = ["--set", "extra_subscribers=1"] \
            if self.record == "all" and "extra_subscribers" not in own else []
        if self.record and "await_recorder" not in own:
            extra += ["--set", "await_recorder=true"]
        return ["--robots", str(self.robots), "--seed", str(self.seed), *extra,
                *self.world_args]


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    # Errors of the run's flags in one line (the parser is `./swarm`'s subparser).
    p.error = types.MethodType(OneLineParser.error, p)  # type: ignore[method-assign]
    p.add_argument("--algorithm", default="pso",
                   help="the learner: pso (default), qlearn-table, qlearn-nn or any installed "
                        "plug-in (./swarm learners)")
    p.add_argument("--robots", type=strict_int, default=4, help="robots in the arena (default 4)")
    p.add_argument("--control", choices=["cc", "cd", "dd"],
                   help="PSO controller discretisation (default cc)")
    p.add_argument("--seed", type=strict_int, default=0, help="run seed (default 0)")
    p.add_argument("--iterations", type=strict_int, help="PSO iterations (default 30)")
    p.add_argument("--particles", type=strict_int, help="PSO particles (default 20)")
    p.add_argument("--episodes", type=strict_int, help="Q-learning episodes (default: the paper's)")
    p.add_argument("--final-evaluations", type=strict_int, help="PSO final tests (default 40)")
    p.add_argument("--evaluation-steps", type=strict_int,
                   help="control steps per evaluation / episode (default 625 = 20 s)")
    p.add_argument("--world-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a world setting, e.g. --world-set wheel_slip=0 (repeatable)")
    p.add_argument("--agent-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an agent or learner setting, e.g. --agent-set gamma=0.9")
    p.add_argument("--out", help="run folder (default runs/<time>-<algorithm>-<robots>r-s<seed>)")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--record", choices=["all", "learning"], default="all",
                     help="topics to record (default all)")
    rec.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--view", action="store_true",
                   help="also start the live view (./swarm view) and print its address")
    p.add_argument("--view-ports", metavar="PAGE,WS", default="8080,8765",
                   help="ports of the live view's page and WebSocket (default 8080,8765)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--max-restarts", type=strict_int, default=0, metavar="N",
                   help="restart a dead agent from its last checkpoint, up to N times in all "
                        "(default 0: a dead agent stops the run)")
    p.add_argument("--part", choices=PARTS, default="all",
                   help="what to start on this host: all (default); world (world, recorder, "
                        "monitor: writes result.json); agents (those of --robot-ids). Every "
                        "host runs the same command but for --part, --robot-ids and --out; "
                        "parts need --domain")
    p.add_argument("--robot-ids", metavar="I,J",
                   help="with --part agents: the robots whose agents start here (default all)")
    p.add_argument("--domain", type=strict_int, metavar="N",
                   help="ROS_DOMAIN_ID of the run (the same on every host) instead of a leased "
                        "free one; refused if another run on this host holds it")
    p.add_argument("--discovery", choices=["localhost", "subnet"],
                   help="DDS discovery range: localhost (default without --domain) or subnet "
                        "(default with --domain: the other hosts of the run)")


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The run the flags describe; ConfigError for a `--world-set` / `--agent-set` that is
    not KEY=VALUE, contradicts a flag or sets what the run decides (see `_own_keys`)."""
    _own_keys(args)
    agent_args: list[str] = []
    for flag, value in (("--control", args.control), ("--iterations", args.iterations),
                        ("--particles", args.particles), ("--episodes", args.episodes)):
        if value is not None:
            agent_args += [flag, str(value)]
    if args.final_evaluations is not None:
        agent_args += ["--set", f"final_evaluations={args.final_evaluations}"]
    if args.evaluation_steps is not None:
        agent_args += ["--set", f"evaluation_steps={args.evaluation_steps}"]
    # --set=ITEM, not --set ITEM: an ITEM that begins with "-" is the node's to refuse (an
    # unknown setting), not its argument parser's (an option without a value)
    agent_args += [f"--set={item}" for item in args.agent_set]
    world_args = [f"--set={item}" for item in args.world_set]
    return RunSpec(args.algorithm, args.robots, args.seed, world_args, agent_args,
                   None if args.no_record else args.record, _view_ports(args), _labels(args))


def _labels(args: argparse.Namespace) -> dict[str, dict[str, str]]:
    """RunSpec.labels: each setting's flag as the user typed it (`--world-set` and
    `--agent-set` items by their key)."""
    both = {"robots": f"--robots {args.robots}", "seed": f"--seed {args.seed}"}
    agent = {**both, "algorithm": f"--algorithm {args.algorithm}"}
    for key in ("control", "iterations", "particles", "episodes", "final_evaluations",
                "evaluation_steps"):
        if getattr(args, key) is not None:
            agent[key] = f"--{key.replace('_', '-')} {getattr(args, key)}"
    world = dict(both)
    for labels, flag, items in ((world, "--world-set", args.world_set),
                                (agent, "--agent-set", args.agent_set)):
        labels.update({item.partition("=")[0].strip(): f"{flag} {item}" for item in items})
    return {"world": world, "agent": agent}


def _view_ports(args: argparse.Namespace) -> tuple[int, int] | None:
    """--view's (page, WebSocket) ports, checked free now: a busy port is a bad flag."""
    if not args.view:
        return None
    import socket

    try:
        ports = tuple(int(v) for v in args.view_ports.split(","))
    except ValueError:
        ports = ()
    if len(ports) != 2 or not all(1 <= v <= 65535 for v in ports) or ports[0] == ports[1]:
        raise ConfigError(f"--view-ports {args.view_ports}: expected two different TCP ports "
                          f"PAGE,WS in 1-65535, e.g. 8080,8765")
    for port in ports:
        with socket.socket() as probe:
            # as the viewer's servers bind: a port that only a past connection's TIME-WAIT
            # sockets hold is free to them (and to us); one that a socket listens on is not
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(("127.0.0.1", port))
            except OSError as exc:
                raise ConfigError(f"--view-ports: port {port} is not free ({exc.strerror}); "
                                  f"choose others with --view-ports PAGE,WS") from None
    return ports[0], ports[1]


# Agent settings that ./swarm run decides for every agent itself.
_RUN_DECIDES = {"robot": "gives each agent its robot (0 to --robots - 1)",
                "checkpoint_dir": "checkpoints every agent into RUN/checkpoints",
                "exit_when_done": "tells the agents when to exit (--part agents)",
                "exit_readers": "tells the agents whom to wait for at exit (--part agents)"}


def _own_keys(args: argparse.Namespace) -> None:
    world = parse_overrides(args.world_set, "--world-set")
    agent = parse_overrides(args.agent_set, "--agent-set")
    both = {"robots": ("--robots", args.robots), "seed": ("--seed", args.seed)}
    contradictions(world, both, "--world-set")
    contradictions(agent, {**both, "algorithm": ("--algorithm", args.algorithm),
                           "control": ("--control", args.control),
                           "iterations": ("--iterations", args.iterations),
                           "particles": ("--particles", args.particles),
                           "episodes": ("--episodes", args.episodes),
                           "final_evaluations": ("--final-evaluations",
                                                 args.final_evaluations),
                           "evaluation_steps": ("--evaluation-steps", args.evaluation_steps)},
                   "--agent-set")
    for key, why in _RUN_DECIDES.items():
        if key in agent:
            raise ConfigError(f"--agent-set {key}={agent[key]}: ./swarm run {why}; remove it")
    readers = world.get("extra_subscribers")
    if (not args.no_record and args.record == "all" and isinstance(readers, int)
            and readers < 1):
        raise ConfigError(f"--world-set extra_subscribers={readers}: with --record all the "
                          f"recorder reads every scan topic, so the world waits for 1 more "
                          f"reader: expected 1 or more (or --record learning, --no-record)")


def check(spec: RunSpec) -> dict[str, Any]:
    """Parse every node's settings as the nodes will; the full configuration, or ConfigError
    naming the flag that set the bad value (`RunSpec.labels`). Settings that each node takes
    but that cannot work in this run are refused too (`_run_checks`), and so is what the
    nodes read from the environment (`SWARM_DISCOVERY_WINDOW`)."""
    discovery_window()
    try:
        world, server, _ = parse_world_settings(spec.world_argv())
    except ConfigError as exc:
        raise _named(exc, spec, "world") from None
    try:
        agents = [parse_agent_settings(spec.agent_argv(i)) for i in range(spec.robots)]
    except ConfigError as exc:
        raise _named(exc, spec, "agent") from None
    agent, learner = agents[0]
    if world.robots != spec.robots:
        raise ConfigError(f"robots = {spec.robots} but the world setting says {world.robots}")
    if server.clock != "lockstep":
        raise ConfigError("./swarm run drives the world in lockstep; start the nodes by hand "
                          "for --clock realtime")
    expected = [_expected(a, p) for a, p in agents]
    _run_checks(spec, world, server, agent, expected)
    return {"world": to_mapping(world), "server": to_mapping(server),
            "agent": {k: v for k, v in to_mapping(agent).items() if k != "robot"},
            "learner": to_mapping(learner),
            "expected_evaluations": expected}


def _label(spec: RunSpec, node: str, key: str, value: Any = None) -> str | None:
    """What the user typed for `key` of `node` ("world" or "agent"); with `value`, a
    `--world-set` / `--agent-set` item as a fallback."""
    labels = {"robots": f"--robots {spec.robots}", "seed": f"--seed {spec.seed}",
              **spec.labels.get(node, {})}
    if key in labels or value is None:
        return labels.get(key)
    return f"--{node}-set {key}={value}"


def _named(exc: ConfigError, spec: RunSpec, node: str) -> ConfigError:
    label = None if exc.setting is None else _label(spec, node, exc.setting)
    return exc if label is None else exc.named(label)


# ./swarm run starts the world and its agents together: an agent joins after Python, rclpy,
# the compiled controller (from numba's cache) and DDS discovery, 2-10 s on 2 cores.
MIN_STARTUP_TIMEOUT = 10.0  # s


def _set_keys(argv: list[str]) -> set[str]:
    """The keys that `--set` items of a node's command line set."""
    items = [a.removeprefix("--set=") for a in argv if a.startswith("--set=")]
    items += [b for a, b in itertools.pairwise(argv) if a == "--set"]
    return {item.partition("=")[0].strip() for item in items}


def _run_checks(spec: RunSpec, world: Any, server: Any, agent: Any,
                expected: list[int]) -> None:
    """ConfigError for world settings that a node takes but that cannot work in this run."""
    steps = max(expected, default=0) * (agent.evaluation_steps + 1) + 1  # + settling steps
    if server.max_steps:
        label = _label(spec, "world", "max_steps", server.max_steps)
        why = (f"the world would stop at step {server.max_steps}, before this run's {steps} "
               f"steps" if server.max_steps < steps else
               f"the run ends the world itself once every evaluation is in ({steps} steps)")
        raise ConfigError(f"{label}: {why}; max_steps is for a world run by hand: remove it")
    if server.startup_timeout < MIN_STARTUP_TIMEOUT:
        label = _label(spec, "world", "startup_timeout", server.startup_timeout)
        raise ConfigError(f"{label}: expected {MIN_STARTUP_TIMEOUT:g} s or more: the run "
                          f"starts the world and the agents together, and an agent takes "
                          f"seconds to start and be discovered (default "
                          f"{ServerConfig().startup_timeout:g} s)")
    default = WorldConfig().control_period
    if world.control_period != default and "evaluation_steps" not in _set_keys(
            spec.agent_argv(0)):
        label = _label(spec, "world", "control_period", world.control_period)
        length = agent.evaluation_steps * default
        fit = max(1, round(length / world.control_period))
        raise ConfigError(
            f"{label}: an evaluation is {agent.evaluation_steps} control steps, so it would "
            f"last {agent.evaluation_steps * world.control_period:g} s instead of "
            f"{length:g} s; give the evaluation length in steps with it: --evaluation-steps "
            f"{fit} for {fit * world.control_period:g} s, or --evaluation-steps "
            f"{agent.evaluation_steps} to keep {agent.evaluation_steps} steps")


def _expected(agent: Any, params: Any) -> int:
    """How many evaluations the agent's learner will run: from a learner built cold (its
    kernels not warmed up: nothing of it runs here; `robot_agent.core.warming`)."""
    from robot_agent.configure import build_learner
    from robot_agent.core.warming import cold

    with cold():
        return int(build_learner(agent, params).total_evaluations)


def default_out(spec: RunSpec, part: RunPart | None = None) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = f"{stamp}-{spec.algorithm}-{spec.robots}r-s{spec.seed}"
    if part is not None and part.name != "all":
        ids = part.agents(spec.robots) if part.name == "agents" else []
        name += f"-{part.name}" + "".join(f"-{i}" for i in ids)
    return toolchain.ROOT / "runs" / name


def run_folder(text: str | None, spec: RunSpec, part: RunPart | None = None) -> Path:
    """The run folder (`--out`, else `default_out`), once known to be a new or empty folder
    that can be made and written; ConfigError naming it otherwise. Nothing is left behind
    (`execute` makes it): a run refused later writes nothing."""
    name = "the run folder" if text is None else "--out"
    if text == "":
        raise ConfigError("--out '': expected a folder path (give . for this folder)")
    if text is not None and "\0" in text:
        raise ConfigError(f"--out {text!r}: expected a folder path (this one holds a NUL "
                          f"byte)")
    out = default_out(spec, part) if text is None else Path(text)
    try:
        out = out.resolve()
        if out.exists() and not out.is_dir():
            raise ConfigError(f"{name} {out} is a file; expected a new or empty folder")
        if out.is_dir() and any(out.iterdir()):
            raise ConfigError(f"the run folder {out} exists and is not empty; pass another "
                              f"--out or remove it")
        made = [p for p in (out, *out.parents) if not p.exists()]  # deepest first
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        finally:
            for folder in made:
                with contextlib.suppress(OSError):
                    folder.rmdir()
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop (Python < 3.13)
        reason = getattr(exc, "strerror", None) or str(exc)
        if getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT):
            reason += " (the disk is full)"
        raise ConfigError(f"{name} {out}: cannot make the run folder there: {reason}"
                          ) from None
    return out


def run_key(spec: RunSpec, config: dict[str, Any]) -> str:
    """Which run this is, for the parts that share a domain on one host: a digest of every
    setting (the same for each part of one run), then a readable summary."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()
    return f"{digest[:16]} {spec.algorithm}, {spec.robots} robots, seed {spec.seed}"
