"""The parts of a run and the supervision of its agents.

A run may be split over hosts (`RunPart`): `--part world` starts the world, the recorder and
the monitor, `--part agents --robot-ids I,J` some of the agents, each part with its own run
folder, all on the `--domain` that every host is given. `LocalAgents` supervises the agents
that this part starts: with `--max-restarts N`, a dead agent is restarted from its last
checkpoint, N times in all, each restart logged with its cause and listed in result.json.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot_agent.core.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from robot_agent.core.learner import learner
from swarm_common.config import ConfigError
from swarmlab.monitor import Monitor
from swarmlab.procs import DOMAIN_IDS, ProcessGroup, Restarts, Spawned, exit_cause

if TYPE_CHECKING:
    from swarmlab.spec import RunSpec

__all__ = ["PARTS", "LocalAgents", "RunPart", "agents_result", "part_from_args", "start_part",
           "write_pids"]

PARTS = ("all", "world", "agents")
# An agent that exited 0 in an agents part: how long its last Evaluations may take to arrive.
_SETTLE = 2.0  # s
VIEW = "view"  # the live viewer's process name (--view)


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
        self.view_ended = False  # the live viewer (--view) exited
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
            if self.restarts.waiting(m) or m.name in self.finished or (
                    m.name == VIEW and self.view_ended):
                continue
            if m.name == VIEW:  # seeing is optional: the run goes on without it
                self.view_ended = True
                self.say(f"the live view stopped (code {m.popen.returncode}); the run goes "
                         f"on without it (logs/{VIEW}.log)")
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
    """The id of the last Evaluation the agent had reported when `checkpoint` was taken."""
    return checkpoint.reported


def channels(algorithm: str, config: dict[str, Any]) -> int:
    """The exchange channels (/pso/particle_<j>/best) of a run's learner."""
    spec = learner(algorithm)
    return spec.channels(spec.settings_from(config["learner"]))


def agents_result(monitor: Monitor, spec: RunSpec, config: dict[str, Any], wall: float,
                   robots: list[int]) -> dict[str, Any]:
    """result.json of an agents part: its robots' counts (the numbers are the world part's)."""
    sim = monitor.sim_time()
    return {"algorithm": spec.algorithm, "robots": spec.robots, "robot_ids": robots,
            "config": config, "wall_time_s": wall, "sim_time_s": sim,
            "evaluations_received": [len(monitor.evaluations[i]) for i in robots],
            "evaluations_expected": [int(config["expected_evaluations"][i]) for i in robots]}


def start_part(spec: RunSpec, out: Path, config: dict[str, Any], part: RunPart,
               group: ProcessGroup, crew: LocalAgents, monitor: Monitor,
               stop_asked: Callable[[], bool], say: Callable[[str], None]) -> None:
    """Start this part's processes: the recorder, the world and the agents, as it has them."""
    if part.name != "agents" and spec.view:
        page, ws = spec.view
        group.spawn(VIEW, ["swarmlab", "view", "--http-port", str(page), "--port", str(ws)])
        say(f"live view: http://127.0.0.1:{page}/  (Foxglove: ws://127.0.0.1:{ws})")
    if part.name != "agents" and spec.record:
        group.spawn("recorder", [
            "swarmlab.recorder", "--bag", str(out / "bag"), "--robots", str(spec.robots),
            "--particles", str(channels(spec.algorithm, config)), "--record", spec.record,
            "--info", str(out / "run_info.yaml")])
    # With restarts, the world steps only once the monitor hears every agent (here or
    # elsewhere): an agent killed early has reported all it did to the monitor that writes
    # result.json, and so resumes from its checkpoint.
    gate = part.name != "agents" and part.max_restarts > 0
    if part.name != "agents" and not gate:
        group.spawn("world", ["sim_server", *spec.world_argv()])
    crew.start(part.agents(spec.robots))
    write_pids(out, group)
    if gate:
        if part.name == "world":
            say("the world starts once every robot's agent is heard (--max-restarts)")
        _await_match(monitor, range(spec.robots), group, stop_asked,
                     float(config["server"]["startup_timeout"]))
        group.spawn("world", ["sim_server", *spec.world_argv()])
        write_pids(out, group)


def _await_match(monitor: Monitor, robots: Sequence[int], group: ProcessGroup,
                 stop_asked: Callable[[], bool], timeout: float) -> None:
    """Until the monitor matched the Evaluation publishers of `robots`, at most `timeout` s
    (then the world starts anyway and times out in its turn if they never come); a process
    that exits or a signal ends the wait: the run's loop sees it."""
    deadline = time.monotonic() + timeout
    while not monitor.matched(robots) and time.monotonic() < deadline:
        if stop_asked() or group.poll():
            return
        monitor.spin(0.05)


def write_pids(out: Path, group: ProcessGroup) -> None:
    (out / "processes.json").write_text(json.dumps(
        {m.name: m.pid for m in group.members}, indent=2))
