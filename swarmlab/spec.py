"""What a run is: `./swarm run`'s command line, the `RunSpec` it makes, and its checks.

Every input is checked here before the first process starts, each refused with a one-line
`ConfigError` that names it: the flags, every `--world-set` / `--agent-set` (parsed as the
nodes will parse them, `check`; one that contradicts a flag, or sets what the run itself
decides, is refused: `spec_from_args`), and the run folder (`run_folder`: made, empty and
writable).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import hashlib
import json
import time
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot_agent.main import parse_settings as parse_agent_settings
from sim_server.main import parse_settings as parse_world_settings
from swarm_common.config import ConfigError, to_mapping
from swarm_common.params import OneLineParser, contradictions, parse_overrides
from swarmlab import toolchain
from swarmlab.parts import PARTS, RunPart

__all__ = ["RunSpec", "add_run_arguments", "check", "default_out", "run_folder", "run_key",
           "spec_from_args"]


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

    def agent_argv(self, robot: int) -> list[str]:
        return ["--robot", str(robot), "--robots", str(self.robots), "--algorithm",
                self.algorithm, "--seed", str(self.seed), *self.agent_args]

    def world_argv(self) -> list[str]:
        # The recorder of all topics reads the scans too: the world waits for it (unless
        # the world's settings say how many readers to wait for).
        own = any(a.removeprefix("--set=").partition("=")[0].strip() == "extra_subscribers"
                  for a in self.world_args)
        extra = ["--set", "extra_subscribers=1"] if self.record == "all" and not own else []
        return ["--robots", str(self.robots), "--seed", str(self.seed), *extra,
                *self.world_args]


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    # Errors of the run's flags in one line (the parser is `./swarm`'s subparser).
    p.error = types.MethodType(OneLineParser.error, p)  # type: ignore[method-assign]
    p.add_argument("--algorithm", default="pso",
                   help="the learner: pso (default), qlearn-table, qlearn-nn or any installed "
                        "plug-in (./swarm learners)")
    p.add_argument("--robots", type=int, default=4, help="robots in the arena (default 4)")
    p.add_argument("--control", choices=["cc", "cd", "dd"],
                   help="PSO controller discretisation (default cc)")
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--iterations", type=int, help="PSO iterations (default 30)")
    p.add_argument("--particles", type=int, help="PSO particles (default 20)")
    p.add_argument("--episodes", type=int, help="Q-learning episodes (default: the paper's)")
    p.add_argument("--final-evaluations", type=int, help="PSO final tests (default 40)")
    p.add_argument("--evaluation-steps", type=int,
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
    p.add_argument("--max-restarts", type=int, default=0, metavar="N",
                   help="restart a dead agent from its last checkpoint, up to N times in all "
                        "(default 0: a dead agent stops the run)")
    p.add_argument("--part", choices=PARTS, default="all",
                   help="what to start on this host: all (default); world (world, recorder, "
                        "monitor: writes result.json); agents (those of --robot-ids). Every "
                        "host runs the same command but for --part, --robot-ids and --out; "
                        "parts need --domain")
    p.add_argument("--robot-ids", metavar="I,J",
                   help="with --part agents: the robots whose agents start here (default all)")
    p.add_argument("--domain", type=int, metavar="N",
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
                   None if args.no_record else args.record, _view_ports(args))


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
            try:
                probe.bind(("127.0.0.1", port))
            except OSError as exc:
                raise ConfigError(f"--view-ports: port {port} is not free ({exc.strerror}); "
                                  f"choose others with --view-ports PAGE,WS") from None
    return ports[0], ports[1]


# Agent settings that ./swarm run decides for every agent itself.
_RUN_DECIDES = {"robot": "gives each agent its robot (0 to --robots - 1)",
                "checkpoint_dir": "checkpoints every agent into RUN/checkpoints",
                "exit_when_done": "tells the agents when to exit (--part agents)"}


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
    """Parse every node's settings as the nodes will; the full configuration, or ConfigError."""
    world, server, _ = parse_world_settings(spec.world_argv())
    agents = [parse_agent_settings(spec.agent_argv(i)) for i in range(spec.robots)]
    agent, learner = agents[0]
    if world.robots != spec.robots:
        raise ConfigError(f"robots = {spec.robots} but the world setting says {world.robots}")
    if server.clock != "lockstep":
        raise ConfigError("./swarm run drives the world in lockstep; start the nodes by hand "
                          "for --clock realtime")
    return {"world": to_mapping(world), "server": to_mapping(server),
            "agent": {k: v for k, v in to_mapping(agent).items() if k != "robot"},
            "learner": to_mapping(learner),
            "expected_evaluations": [_expected(a, p) for a, p in agents]}


def _expected(agent: Any, params: Any) -> int:
    from robot_agent.main import build_learner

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
