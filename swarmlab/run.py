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

Agents checkpoint into `RUN/checkpoints`. With `--max-restarts N`, a dead agent is restarted
from its last checkpoint (`LocalAgents`), N times in all, and the run goes on; result.json
lists the restarts. A run may also be split over hosts (`RunPart`): `--part world` starts
the world, the recorder and the monitor, `--part agents --robot-ids I,J` some of the agents,
each part with its own run folder, all on the `--domain` that every host is given.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml

from robot_agent.core.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from robot_agent.main import parse_settings as parse_agent_settings
from sim_server.main import parse_settings as parse_world_settings
from swarm_common.config import ConfigError, to_mapping
from swarmlab import provenance, toolchain
from swarmlab.monitor import Monitor, Progress
from swarmlab.procs import (
    DOMAIN_IDS,
    DomainBusy,
    DomainLease,
    ProcessGroup,
    Restarts,
    Spawned,
    exit_cause,
    ros_environment,
)

__all__ = ["LocalAgents", "RunFailed", "RunInterrupted", "RunLog", "RunPart", "RunSpec",
           "StopSignals", "add_run_arguments", "demo", "execute", "run_from_args"]

PARTS = ("all", "world", "agents")
# An agent that exited 0 in an agents part: how long its last Evaluations may take to arrive.
_SETTLE = 2.0  # s
# An agents part whose evaluations are all in: how long its agents may take to exit.
_EXIT_GRACE = 15.0  # s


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
            robot_ids = tuple(int(t) for t in ids_text.split(","))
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


def run_key(spec: RunSpec, config: dict[str, Any]) -> str:
    """Which run this is, for the parts that share a domain on one host: a digest of every
    setting (the same for each part of one run), then a readable summary."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()
    return f"{digest[:16]} {spec.algorithm}, {spec.robots} robots, seed {spec.seed}"


def execute(spec: RunSpec, out: Path, progress: bool = True,
            config: dict[str, Any] | None = None, part: RunPart | None = None) -> dict[str, Any]:
    """Run `spec` (the `part` of it started here, default all) to the end; write and return
    result.json's content.

    Raises DomainBusy (before anything is written or started) if `part.domain` is held by
    another run on this host, RunInterrupted after SIGINT, SIGTERM or SIGHUP (when called
    from the main thread), RunFailed if a process died (beyond `part.max_restarts`, for
    agents) or did not stop cleanly; result.json is written in every case, once every
    process of the run is gone.
    """
    config = config or check(spec)
    part = part or RunPart()
    agents = part.agents(spec.robots)
    run_id = out.name
    report = ""
    # Signals first, the lease inside: it is released only after every child is gone.
    with StopSignals() as signals:
        lease = DomainLease() if part.domain is None else \
            DomainLease.join(part.domain, run_key(spec, config))
        with lease, RunLog(out / "logs" / "run.log") as log:
            if agents:  # what this part's agents are told on top of the run's settings
                config = {**config, "agent": {**config["agent"], "exit_when_done":
                                              part.name == "agents",
                                              "checkpoint_dir": str(out / "checkpoints")}}
            info = provenance.run_info(run_id, spec.seed, spec.algorithm, spec.robots, config)
            (out / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
            (out / "run_info.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
            env = ros_environment(lease.domain, discovery=part.discovery)
            os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID",
                                                   "ROS_AUTOMATIC_DISCOVERY_RANGE")})
            group = ProcessGroup(env=env, log_dir=out / "logs", lease=lease)
            monitor = Monitor(spec.algorithm, spec.robots, config, lease.domain,
                              robot_ids=agents if part.name == "agents" else None)
            bar = Progress(enabled=progress)

            def say(text: str) -> None:
                bar.note(text)
                log.write(text)

            crew = LocalAgents(spec, out, group, monitor, part, say)
            where = f"ROS domain {lease.domain}, {part.discovery} discovery; part {part.name}"
            if part.name == "agents":
                where += f": agents {', '.join(map(str, agents))}"
            if part.name == "all":
                log.write(where)
            else:  # the other hosts need the same domain: say it
                say(where)
            t0 = time.monotonic()
            wall = 0.0
            interrupted: signal.Signals | None = None  # the signal that stopped the run
            try:
                _start(spec, out, config, part, group, crew, monitor, signals, say)
                complete_since: float | None = None
                while True:
                    if part.name != "agents" and monitor.complete():
                        break
                    if part.name == "agents":
                        if crew.all_finished():
                            break
                        if monitor.complete():  # every Evaluation is in: they are exiting
                            complete_since = complete_since or time.monotonic()
                            if time.monotonic() - complete_since > _EXIT_GRACE:
                                break
                    monitor.spin(0.2)
                    interrupted = signals.received
                    if interrupted is not None:
                        break
                    dead = crew.exits(time.monotonic() - t0)
                    if dead:
                        report = _death_report(dead, crew.budget_note(dead))
                        break
                    if crew.restart_due():
                        _write_pids(out, group)
                    line = monitor.progress_line(time.monotonic() - t0)
                    bar.show(line)
                    log.progress(monitor.received(), line)
                wall = time.monotonic() - t0
                bar.done(monitor.progress_line(wall))
                log.write(monitor.progress_line(wall))
                if not report and interrupted is None:
                    monitor.spin(0.2)  # the last status of the world
            finally:
                # Also on an unexpected error; it propagates once every child is gone.
                codes = group.stop()
                monitor.close()
            not_restarted = crew.cancel_pending()  # dead agents of a run that is complete
            bad = {k: v for k, v in codes.items() if v not in (0, -2) and k not in not_restarted}
            if not report and interrupted is None and bad:
                report = f"processes did not stop cleanly: {bad} (logs in {out / 'logs'})"
            # Still inside StopSignals: a late signal cannot cut result.json short.
            status = ("interrupted" if interrupted is not None else "failed" if report
                      else "completed")
            done = (_agents_result(monitor, spec, config, wall, agents)
                    if part.name == "agents" else monitor.result(config, wall))
            result = {"status": status, **done}
            if interrupted is not None:
                result["signal"] = interrupted.name
            if report:
                result["report"] = report
            result.update({
                "run_id": run_id, "seed": spec.seed, "git_commit": info["git_commit"],
                "out": str(out), "part": part.name, "domain": lease.domain,
                "discovery": part.discovery,
                "bag": str(out / "bag") if spec.record and part.name != "agents" else None,
                "max_restarts": part.max_restarts, "restarts": crew.records,
                # Evaluations received again: run anew by restarted agents (deduplicated).
                "evaluations_redone": sum(monitor.redone), "exit_codes": codes})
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


class LocalAgents:
    """The agents this part starts, supervised.

    Each writes its checkpoints into `RUN/checkpoints`. One that exits while it is still
    needed (any exit in a full run; in an agents part, any but exit 0 with every Evaluation
    in) is restarted after `RESTART_DELAY` from its last checkpoint (`--resume`; from
    scratch if there is none yet), while `--max-restarts` lasts; each restart is logged with
    its cause and recorded in `records` (result.json's `restarts`).
    """

    def __init__(self, spec: RunSpec, out: Path, group: ProcessGroup, monitor: Monitor,
                 part: RunPart, say: Callable[[str], None]) -> None:
        self.spec, self.group, self.monitor, self.part, self.say = spec, group, monitor, part, say
        self.checkpoints = out / "checkpoints"
        self.restarts = Restarts(part.max_restarts)
        self.records: list[dict[str, Any]] = []
        self.robot_of: dict[str, int] = {}  # process name -> robot
        self.finished: set[str] = set()  # agents part: exited 0 with every Evaluation in
        self._pending: dict[str, dict[str, Any]] = {}  # process name -> its restart's record

    def argv(self, robot: int, resume: Path | None = None) -> list[str]:
        argv = ["robot_agent", *self.spec.agent_argv(robot),
                "--checkpoint-dir", str(self.checkpoints)]
        if self.part.name == "agents":  # this host's part ends when its agents are done
            argv.append("--exit-when-done")
        return argv + (["--resume", str(resume)] if resume is not None else [])

    def start(self, robots: list[int]) -> None:
        if robots:
            self.checkpoints.mkdir(parents=True, exist_ok=True)
        for i in robots:
            self.robot_of[f"agent_{i}"] = i
            self.group.spawn(f"agent_{i}", self.argv(i))

    def all_finished(self) -> bool:
        return len(self.finished) == len(self.robot_of)

    def exits(self, wall: float) -> list[Spawned]:
        """Take in the members that exited since: an agent done (agents part), an agent to
        restart; the others (world, recorder, an agent beyond the budget) are returned: they
        end the run."""
        fatal = []
        for m in self.group.poll():
            if self.restarts.waiting(m) or m.name in self.finished:
                continue
            robot = self.robot_of.get(m.name)
            if robot is None:
                fatal.append(m)
            elif self.part.name == "agents" and m.popen.returncode == 0 and self._in(robot):
                self.finished.add(m.name)
            elif self.restarts.schedule(m):
                self._note_death(m, robot, wall)
            else:
                fatal.append(m)
        return fatal

    def _in(self, robot: int) -> bool:
        """Whether every Evaluation of `robot` is in (waiting up to `_SETTLE` for the last)."""
        deadline = time.monotonic() + _SETTLE
        while not self.monitor.robot_complete(robot) and time.monotonic() < deadline:
            self.monitor.spin(0.1)
        return self.monitor.robot_complete(robot)

    def _note_death(self, m: Spawned, robot: int, wall: float) -> None:
        code = m.popen.returncode
        sim = self.monitor.sim_time()
        record: dict[str, Any] = {
            "robot": robot, "process": m.name, "pid": m.pid, "exit_code": code,
            "cause": exit_cause(code), "wall_time_s": wall, "sim_time_s": sim,
            "resumed_from": None, "checkpoint": None, "evaluations_redone": None,
            "restarted_pid": None, "log": None}
        self.records.append(record)
        self._pending[m.name] = record
        r = self.restarts
        self.say(f"{m.name} (pid {m.pid}) {exit_cause(code)} at wall {wall:.1f} s, sim "
                 f"{sim:.1f} s: restart {r.used} of {r.limit} (--max-restarts) in {r.delay} s")

    def restart_due(self) -> bool:
        """Restart the dead agents whose delay is over; whether any was."""
        due = self.restarts.due()
        for m in due:
            robot, record = self.robot_of[m.name], self._pending.pop(m.name)
            path = self.checkpoints / f"robot_{robot}.npz"
            resume: Path | None = None
            label: dict[str, int] | None = None
            reported = 0  # the last evaluation id the checkpoint had reported
            why = "no checkpoint yet"
            if path.is_file():
                try:
                    checkpoint = load_checkpoint(path)
                except (CheckpointError, OSError) as exc:
                    why = f"its checkpoint cannot be read: {exc}"
                else:
                    reported = _reported(checkpoint)
                    if self.monitor.has_all_up_to(robot, reported):
                        resume, label = path, dict(checkpoint.label)
                    else:  # they would never come again: the run could not complete
                        why = (f"the monitor missed some of the {reported} evaluations before "
                               f"its checkpoint")
                        reported = 0
            redone = self.monitor.reported_after(robot, reported)
            new = self.group.respawn(m, self.argv(robot, resume), self.restarts.log_name(m))
            record.update(resumed_from=label, checkpoint=str(resume) if resume else None,
                          evaluations_redone=redone, restarted_pid=new.pid,
                          log=str(new.log_path))
            start = (f"from {path} ({', '.join(f'{k} {v}' for k, v in label.items())})"
                     if label is not None else f"from scratch ({why})")
            self.say(f"restarted {m.name} as pid {new.pid} {start}; it runs {redone} "
                     f"evaluations again; log {new.log_path}")
        return bool(due)

    def cancel_pending(self) -> set[str]:
        """Restarts still waiting when the run ends are not made: their process names."""
        for record in self._pending.values():
            record["cause"] += "; not restarted: the run ended first"
        names = set(self._pending)
        self._pending.clear()
        return names

    def budget_note(self, dead: list[Spawned]) -> str:
        if self.restarts.limit == 0 or not any(m.name in self.robot_of for m in dead):
            return ""
        return (f"the restart budget is spent (--max-restarts {self.restarts.limit}: "
                f"{self.restarts.used} of {self.restarts.limit} used)")


def _reported(checkpoint: Checkpoint) -> int:
    """The id of the last Evaluation the agent had reported when `checkpoint` was taken
    (PSO: its evaluation counter; Q-learning: the episodes finished, ids 1..e)."""
    if checkpoint.algorithm == "pso":
        return int(checkpoint.state.scalars["evaluation"])
    return int(checkpoint.label["episode"])


def _agents_result(monitor: Monitor, spec: RunSpec, config: dict[str, Any], wall: float,
                   robots: list[int]) -> dict[str, Any]:
    """result.json of an agents part: its robots' counts (the numbers are the world part's)."""
    sim = monitor.sim_time()
    return {"algorithm": spec.algorithm, "robots": spec.robots, "robot_ids": robots,
            "config": config, "wall_time_s": wall, "sim_time_s": sim,
            "evaluations_received": [len(monitor.evaluations[i]) for i in robots],
            "evaluations_expected": [int(config["expected_evaluations"][i]) for i in robots]}


def _start(spec: RunSpec, out: Path, config: dict[str, Any], part: RunPart,
           group: ProcessGroup, crew: LocalAgents, monitor: Monitor, signals: StopSignals,
           say: Callable[[str], None]) -> None:
    """Start this part's processes: the recorder, the world and the agents, as it has them."""
    if part.name != "agents" and spec.record:
        group.spawn("recorder", [
            "swarmlab.recorder", "--bag", str(out / "bag"), "--robots", str(spec.robots),
            "--particles", str(config["learner"].get("particles", 0)), "--record", spec.record,
            "--info", str(out / "run_info.yaml")])
    # With restarts, the world steps only once the monitor hears every agent (here or
    # elsewhere): an agent killed early has reported all it did to the monitor that writes
    # result.json, and so resumes from its checkpoint.
    gate = part.name != "agents" and part.max_restarts > 0
    if part.name != "agents" and not gate:
        group.spawn("world", ["sim_server", *spec.world_argv()])
    crew.start(part.agents(spec.robots))
    _write_pids(out, group)
    if gate:
        if part.name == "world":
            say("the world starts once every robot's agent is heard (--max-restarts)")
        _await_match(monitor, range(spec.robots), group, signals,
                     float(config["server"]["startup_timeout"]))
        group.spawn("world", ["sim_server", *spec.world_argv()])
        _write_pids(out, group)


def _await_match(monitor: Monitor, robots: Sequence[int], group: ProcessGroup,
                 signals: StopSignals, timeout: float) -> None:
    """Until the monitor matched the Evaluation publishers of `robots`, at most `timeout` s
    (then the world starts anyway and times out in its turn if they never come); a process
    that exits or a signal ends the wait: the run's loop sees it."""
    deadline = time.monotonic() + timeout
    while not monitor.matched(robots) and time.monotonic() < deadline:
        if signals.received is not None or group.poll():
            return
        monitor.spin(0.05)


def _write_pids(out: Path, group: ProcessGroup) -> None:
    (out / "processes.json").write_text(json.dumps(
        {m.name: m.pid for m in group.members}, indent=2))


def _finite(value: Any) -> Any:
    """`value` with every NaN or infinity replaced by None (null: strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _death_report(dead: list[Any], note: str = "") -> str:
    lines = []
    for m in dead:
        tail = ""
        if m.log_path and m.log_path.exists():
            tail = "\n    ".join(m.log_path.read_text(errors="replace").strip().splitlines()[-8:])
        lines.append(f"{m.name} (pid {m.pid}) exited with code {m.popen.returncode}; "
                     f"the end of its log ({m.log_path}):\n    {tail}")
    head = "a process of the run died, so the run was stopped"
    if note:
        head = f"a process of the run died and {note}, so the run was stopped"
    return f"{head}:\n" + "\n".join(lines)


def _number(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def summary(result: dict[str, Any]) -> str:
    restarts = result.get("restarts") or []
    again = (f"; {len(restarts)} agent restarts, {result['evaluations_redone']} evaluations "
             f"run again" if restarts else "")
    if result.get("part") == "agents":
        return (f"agents {', '.join(map(str, result['robot_ids']))} done: evaluations "
                f"{sum(result['evaluations_received'])}/{sum(result['evaluations_expected'])}"
                f", wall time {result['wall_time_s']:.0f} s{again}\n"
                f"results: {result['out']}/result.json")
    final = result["final"]
    lines = [f"final performance: {_number(final['mean'])} +- {_number(final['std'])} "
             f"(n = {final['n']}, {final['what']})",
             f"wall time {result['wall_time_s']:.0f} s, simulated {result['sim_time_s']:.0f} s "
             f"(real-time factor {result['real_time_factor'] or 0.0:.1f}), missed commands "
             f"{result['missed_commands']}{again}",
             f"results: {result['out']}/result.json"]
    if result.get("bag"):
        lines.append(f"bag:     {result['bag']}  (./swarm bag info {result['bag']})")
    return "\n".join(lines)


def run_from_args(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    try:
        config = check(spec)
        part = part_from_args(args)
    except ConfigError as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).resolve() if args.out else default_out(spec, part)
    if out.exists() and any(out.iterdir()):
        print(f"./swarm run: the run folder {out} exists and is not empty; pass another "
              f"--out or remove it", file=sys.stderr)
        return 2
    try:
        result = execute(spec, out, progress=not args.quiet, config=config, part=part)
    except DomainBusy as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 2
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
        no_record=False, quiet=False, max_restarts=0, part="all", robot_ids=None, domain=None,
        discovery=None)
    steps = 4 * 2 * 2 * 626 + 10 * 626
    print(f"demo: distributed PSO, 4 robots, 8 particles x 4 iterations + 10 final tests "
          f"({steps} lockstep steps = {steps * 0.032:.0f} s simulated); recorded to {ns.out}",
          flush=True)
    return run_from_args(ns)
