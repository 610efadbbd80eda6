"""`./swarm run`: the world, one agent per robot and a recorder, as separate processes.

Every setting is parsed and checked before the first process starts. The run gets a ROS
domain of its own; a monitor (in this process) follows the agents' Evaluation messages and
the shared personal bests, shows progress, and writes `result.json`. Ctrl-C, or any process
dying, stops every process of the run (by pid) and ends with a report and a non-zero code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot_agent.main import parse_settings as parse_agent_settings
from sim_server.main import parse_settings as parse_world_settings
from swarm_common.config import ConfigError, to_mapping
from swarmlab import provenance, toolchain
from swarmlab.monitor import Monitor, Progress
from swarmlab.procs import DomainLease, ProcessGroup, ros_environment

__all__ = ["RunSpec", "add_run_arguments", "demo", "execute", "run_from_args"]


@dataclass
class RunSpec:
    """What to run; `world_args` / `agent_args` are the nodes' own command lines."""

    algorithm: str = "pso"
    robots: int = 4
    seed: int = 0
    world_args: list[str] = field(default_factory=list)
    agent_args: list[str] = field(default_factory=list)
    record: str | None = "all"  # "all", "learning" or None

    def agent_argv(self, robot: int) -> list[str]:
        return ["--robot", str(robot), "--robots", str(self.robots), "--algorithm",
                self.algorithm, "--seed", str(self.seed), *self.agent_args]

    def world_argv(self) -> list[str]:
        # The recorder of all topics reads the scans too: the world waits for it.
        extra = ["--set", "extra_subscribers=1"] if self.record == "all" else []
        return ["--robots", str(self.robots), "--seed", str(self.seed), *extra,
                *self.world_args]


class RunFailed(RuntimeError):
    """A process of the run died or the run was interrupted; the message says which."""


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algorithm", default="pso", choices=["pso", "qlearn-table", "qlearn-nn"])
    p.add_argument("--robots", type=int, default=4, help="robots in the arena (default 4)")
    p.add_argument("--control", choices=["cc", "cd", "dd"], default="cc",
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
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    agent_args: list[str] = []
    for flag, value in (("--control", args.control), ("--iterations", args.iterations),
                        ("--particles", args.particles), ("--episodes", args.episodes)):
        if value is not None:
            agent_args += [flag, str(value)]
    if args.final_evaluations is not None:
        agent_args += ["--set", f"final_evaluations={args.final_evaluations}"]
    if args.evaluation_steps is not None:
        agent_args += ["--set", f"evaluation_steps={args.evaluation_steps}"]
    for item in args.agent_set:
        agent_args += ["--set", item]
    world_args: list[str] = []
    for item in args.world_set:
        world_args += ["--set", item]
    return RunSpec(args.algorithm, args.robots, args.seed, world_args, agent_args,
                   None if args.no_record else args.record)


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


def default_out(spec: RunSpec) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return toolchain.ROOT / "runs" / f"{stamp}-{spec.algorithm}-{spec.robots}r-s{spec.seed}"


def execute(spec: RunSpec, out: Path, progress: bool = True,
            config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run `spec` to the end; write and return result.json's content. Raises RunFailed."""
    config = config or check(spec)
    out.mkdir(parents=True, exist_ok=True)
    run_id = out.name
    info = provenance.run_info(run_id, spec.seed, spec.algorithm, spec.robots, config)
    (out / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    (out / "run_info.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
    with DomainLease() as lease:
        env = ros_environment(lease.domain)
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
        group = ProcessGroup(env=env, log_dir=out / "logs")
        monitor = Monitor(spec.algorithm, spec.robots, config, lease.domain)
        bar = Progress(enabled=progress)
        t0 = time.monotonic()
        try:
            if spec.record:
                group.spawn("recorder", ["swarmlab.recorder", "--bag", str(out / "bag"),
                                         "--robots", str(spec.robots), "--particles",
                                         str(config["learner"].get("particles", 0)),
                                         "--record", spec.record,
                                         "--info", str(out / "run_info.yaml")])
            group.spawn("world", ["sim_server", *spec.world_argv()])
            for i in range(spec.robots):
                group.spawn(f"agent_{i}", ["robot_agent", *spec.agent_argv(i)])
            (out / "processes.json").write_text(json.dumps(
                {m.name: m.pid for m in group.members}, indent=2))
            while not monitor.complete():
                monitor.spin(0.2)
                dead = group.poll()
                if dead:
                    raise RunFailed(_death_report(dead))
                bar.show(monitor.progress_line(time.monotonic() - t0))
            bar.done(monitor.progress_line(time.monotonic() - t0))
            wall = time.monotonic() - t0
            monitor.spin(0.2)  # the last status of the world
        except KeyboardInterrupt:
            bar.done("interrupted")
            raise RunFailed("interrupted (Ctrl-C): every process of the run was stopped") \
                from None
        finally:
            codes = group.stop()
            monitor.close()
        bad = {k: v for k, v in codes.items() if v not in (0, -2)}
        if bad:
            raise RunFailed(f"processes did not stop cleanly: {bad} (logs in {out / 'logs'})")
    result = monitor.result(config, wall)
    result.update({"run_id": run_id, "seed": spec.seed, "git_commit": info["git_commit"],
                   "out": str(out), "bag": str(out / "bag") if spec.record else None})
    (out / "result.json").write_text(json.dumps(result, indent=2))
    return result


def _death_report(dead: list[Any]) -> str:
    lines = []
    for m in dead:
        tail = ""
        if m.log_path and m.log_path.exists():
            tail = "\n    ".join(m.log_path.read_text(errors="replace").strip().splitlines()[-8:])
        lines.append(f"{m.name} (pid {m.pid}) exited with code {m.popen.returncode}; "
                     f"the end of its log ({m.log_path}):\n    {tail}")
    return "a process of the run died, so the run was stopped:\n" + "\n".join(lines)


def summary(result: dict[str, Any]) -> str:
    final = result["final"]
    lines = [f"final performance: {final['mean']:.3f} +- {final['std']:.3f} "
             f"(n = {final['n']}, {final['what']})",
             f"wall time {result['wall_time_s']:.0f} s, simulated {result['sim_time_s']:.0f} s "
             f"(real-time factor {result['real_time_factor']:.1f}), missed commands "
             f"{result['missed_commands']}",
             f"results: {result['out']}/result.json"]
    if result.get("bag"):
        lines.append(f"bag:     {result['bag']}  (./swarm bag info {result['bag']})")
    return "\n".join(lines)


def run_from_args(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    try:
        config = check(spec)
    except ConfigError as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).resolve() if args.out else default_out(spec)
    if out.exists() and any(out.iterdir()):
        print(f"./swarm run: the run folder {out} exists and is not empty; pass another "
              f"--out or remove it", file=sys.stderr)
        return 2
    try:
        result = execute(spec, out, progress=not args.quiet, config=config)
    except RunFailed as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 1
    print(summary(result))
    return 0


def default_demo_out() -> Path:
    return toolchain.ROOT / "runs" / time.strftime("demo-%Y%m%d-%H%M%S")


def demo(args: argparse.Namespace) -> int:
    """A short recorded 4-robot PSO run: 8 particles, 4 iterations, 10 final tests."""
    ns = argparse.Namespace(
        algorithm="pso", robots=4, control="cc", seed=7, iterations=4, particles=8,
        episodes=None, final_evaluations=10, evaluation_steps=None, world_set=[],
        agent_set=[], out=args.out or str(default_demo_out()), record="all",
        no_record=False, quiet=False)
    steps = 4 * 2 * 2 * 626 + 10 * 626
    print(f"demo: distributed PSO, 4 robots, 8 particles x 4 iterations + 10 final tests "
          f"({steps} lockstep steps = {steps * 0.032:.0f} s simulated); recorded to {ns.out}",
          flush=True)
    return run_from_args(ns)
