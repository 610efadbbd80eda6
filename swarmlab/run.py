"""`./swarm run`: the world, one agent per robot and a recorder, as separate processes.

Every setting is parsed and checked before the first process starts. The run gets a ROS
domain of its own; a monitor (in this process) follows the agents' Evaluation messages and
the shared personal bests, shows progress, and writes `result.json`.

Every run ends the same way, whatever ends it: every process of the run is stopped by pid
(SIGINT first, so the recorder closes its bag), the domain is released only after the last
of them is gone, and `result.json` is written with a `status`: "completed"; "interrupted"
(SIGINT, SIGTERM or SIGHUP to this process: the signal's name and what was done so far;
exit code 128 + the signal's number); or "failed" (a process died: the report; exit code 1).
If this process is SIGKILLed, its children get SIGTERM from the kernel (`ProcessGroup`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml

from robot_agent.main import parse_settings as parse_agent_settings
from sim_server.main import parse_settings as parse_world_settings
from swarm_common.config import ConfigError, to_mapping
from swarmlab import provenance, toolchain
from swarmlab.monitor import Monitor, Progress
from swarmlab.procs import DomainLease, ProcessGroup, ros_environment

__all__ = ["RunFailed", "RunInterrupted", "RunLog", "RunSpec", "StopSignals",
           "add_run_arguments", "demo", "execute", "run_from_args"]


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
    """A process of the run died or the run was interrupted; the message says which.

    `result` is what was written to result.json (None if the run never started)."""

    def __init__(self, message: str, result: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.result = result


class RunInterrupted(RunFailed):
    """The run was stopped by a signal (`signum`) to this process."""

    def __init__(self, message: str, signum: int, result: dict[str, Any] | None = None) -> None:
        super().__init__(message, result)
        self.signum = signum


class StopSignals:
    """While active, SIGINT, SIGTERM and SIGHUP only note that a stop was asked for.

    The run's loop reads `received` and stops the run itself, so no signal can cut the
    stopping short (a KeyboardInterrupt-style exception could land inside `stop()` and leave
    children behind). SIGHUP left ignored by the caller (nohup) stays ignored; SIGINT is
    taken even when ignored (a script's shell starts background jobs so), as the nodes do,
    so that SIGINT, the first of `ProcessGroup.stop`'s signals, always stops a run cleanly.
    Outside the main thread Python cannot handle signals: nothing is installed there.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.received: signal.Signals | None = None
        self._previous: dict[signal.Signals, Any] = {}

    def _note(self, signum: int, frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signal.Signals(signum)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                previous = signal.getsignal(sig)
                if sig == signal.SIGHUP and previous == signal.SIG_IGN:
                    continue
                self._previous[sig] = previous
                signal.signal(sig, self._note)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()


class RunLog:
    """`logs/run.log`, this process's own log: the progress line whenever the evaluations
    received changed (at most once a second), and how the run ended, also where no
    terminal is left to tell (SIGHUP)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "a", buffering=1)  # line-buffered: readable while running
        self._evaluations = -1
        self._last = -math.inf
        self._previous = ""

    def progress(self, evaluations: int, line: str) -> None:
        now = time.monotonic()
        if evaluations != self._evaluations and now - self._last >= 1.0:
            self.write(line)
            self._evaluations, self._last = evaluations, now

    def write(self, text: str) -> None:
        if text != self._previous:
            self._file.write(f"[{time.strftime('%H:%M:%S')}] {text}\n")
            self._previous = text

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self._file.close()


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
    """Run `spec` to the end; write and return result.json's content.

    Raises RunInterrupted after SIGINT, SIGTERM or SIGHUP (when called from the main
    thread), RunFailed if a process died or did not stop cleanly; result.json is written
    in every case, once every process of the run is gone.
    """
    config = config or check(spec)
    out.mkdir(parents=True, exist_ok=True)
    run_id = out.name
    info = provenance.run_info(run_id, spec.seed, spec.algorithm, spec.robots, config)
    (out / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    (out / "run_info.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
    report = ""
    # Signals first, the lease inside: it is released only after every child is gone.
    with StopSignals() as signals, DomainLease() as lease, \
            RunLog(out / "logs" / "run.log") as log:
        env = ros_environment(lease.domain)
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
        group = ProcessGroup(env=env, log_dir=out / "logs", lease=lease)
        monitor = Monitor(spec.algorithm, spec.robots, config, lease.domain)
        bar = Progress(enabled=progress)
        t0 = time.monotonic()
        wall = 0.0
        interrupted: signal.Signals | None = None  # the signal that stopped the run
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
                interrupted = signals.received
                if interrupted is not None:
                    break
                dead = group.poll()
                if dead:
                    report = _death_report(dead)
                    break
                line = monitor.progress_line(time.monotonic() - t0)
                bar.show(line)
                log.progress(sum(len(e) for e in monitor.evaluations), line)
            wall = time.monotonic() - t0
            bar.done(monitor.progress_line(wall))
            log.write(monitor.progress_line(wall))
            if not report and interrupted is None:
                monitor.spin(0.2)  # the last status of the world
        finally:
            # Also on an unexpected error; it propagates once every child is gone.
            codes = group.stop()
            monitor.close()
        bad = {k: v for k, v in codes.items() if v not in (0, -2)}
        if not report and interrupted is None and bad:
            report = f"processes did not stop cleanly: {bad} (logs in {out / 'logs'})"
        # Still inside StopSignals: a late signal cannot cut result.json short.
        status = "interrupted" if interrupted is not None else "failed" if report else "completed"
        result = {"status": status, **monitor.result(config, wall)}
        if interrupted is not None:
            result["signal"] = interrupted.name
        if report:
            result["report"] = report
        result.update({"run_id": run_id, "seed": spec.seed, "git_commit": info["git_commit"],
                       "out": str(out), "bag": str(out / "bag") if spec.record else None,
                       "exit_codes": codes})
        result = _finite(result)
        (out / "result.json").write_text(json.dumps(result, indent=2, allow_nan=False))
        if interrupted is not None:
            ending = (f"interrupted by {interrupted.name}: every process of the run was "
                      f"stopped; results so far: {out / 'result.json'}")
        elif report:
            ending = f"{report}\nresults so far: {out / 'result.json'}"
        else:
            ending = f"completed; results: {out / 'result.json'}"
        log.write(ending)
    if interrupted is not None:
        raise RunInterrupted(ending, int(interrupted), result)
    if report:
        raise RunFailed(ending, result)
    return result


def _finite(value: Any) -> Any:
    """`value` with every NaN or infinity replaced by None (null: strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _death_report(dead: list[Any]) -> str:
    lines = []
    for m in dead:
        tail = ""
        if m.log_path and m.log_path.exists():
            tail = "\n    ".join(m.log_path.read_text(errors="replace").strip().splitlines()[-8:])
        lines.append(f"{m.name} (pid {m.pid}) exited with code {m.popen.returncode}; "
                     f"the end of its log ({m.log_path}):\n    {tail}")
    return "a process of the run died, so the run was stopped:\n" + "\n".join(lines)


def _number(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def summary(result: dict[str, Any]) -> str:
    final = result["final"]
    lines = [f"final performance: {_number(final['mean'])} +- {_number(final['std'])} "
             f"(n = {final['n']}, {final['what']})",
             f"wall time {result['wall_time_s']:.0f} s, simulated {result['sim_time_s']:.0f} s "
             f"(real-time factor {result['real_time_factor'] or 0.0:.1f}), missed commands "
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
    except RunInterrupted as exc:
        _tell(f"./swarm run: {exc}", sys.stderr)
        return 128 + exc.signum  # the shells' convention: 130 SIGINT, 143 SIGTERM, 129 SIGHUP
    except RunFailed as exc:
        _tell(f"./swarm run: {exc}", sys.stderr)
        return 1
    _tell(summary(result), sys.stdout)
    return 0


def _tell(text: str, stream: Any) -> None:
    """Print `text`; a terminal that hung up (SIGHUP's usual cause) is not an error here."""
    try:
        print(text, file=stream, flush=True)
    except OSError:
        pass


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
