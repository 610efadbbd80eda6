"""The parts of a run and the supervision of its agents.

A run may be split over hosts (`swarmlab.spec.RunPart`): `--part world` starts the world,
the recorder and the monitor, `--part agents --robot-ids I,J` some of the agents, each part
with its own run folder, all on the `--domain` that every host is given. `LocalAgents`
supervises the agents that this part starts: with `--max-restarts N`, a dead agent is
restarted from its last checkpoint, N times in all, each restart logged with its cause and
listed in result.json.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from robot_agent.core.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from robot_agent.core.learner import learner
from swarmlab.fingerprint import publish, wait_for_world
from swarmlab.monitor import Monitor
from swarmlab.procs import ProcessGroup, Restarts, Spawned, exit_cause
from swarmlab.spec import RunPart, RunSpec

__all__ = ["NO_RESTART", "LocalAgents", "LostWatch", "PartRefused", "agents_result",
           "start_part", "write_pids"]

# Exit codes of an agent that a restart would not mend (robot_agent's): 2 it refused its
# settings (or its robot is driven by another agent), 3 it found no world (none came, or
# it went away), 4 its learner failed (a restart would replay the same steps).
NO_RESTART = {2: "it refused to start", 3: "it found no world", 4: "its learner failed"}
# An agent that exited 0 in an agents part: how long its last Evaluations may take to arrive.
_SETTLE = 2.0  # s
VIEW = "view"  # the live viewer's process name (--view)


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
        self.killed: dict[str, str] = {}  # process name -> why the run killed it
        self.fingerprint_pub: Any = None  # the run's fingerprint (world part), while it runs
        self.spawned_at: dict[int, float] = {}  # robot -> when its agent was (re)started

    def argv(self, robot: int, resume: Path | None = None) -> list[str]:
        argv = ["robot_agent", *self.spec.agent_argv(robot),
                "--checkpoint-dir", str(self.checkpoints)]
        if self.part.name == "agents":  # this host's part ends when its agents are done
            argv.append("--exit-when-done")
            # Done, an agent exits only once the readers of its Evaluations that this host
            # sees now (this part's monitor, the world part's monitor and recorder) read its
            # own: a restarted agent can be done before they discover it.
            readers = self.monitor.evaluation_readers(robot)
            if readers:
                argv += ["--set", f"exit_readers=[{','.join(readers)}]"]
        return argv + (["--resume", str(resume)] if resume is not None else [])

    def start(self, robots: list[int]) -> None:
        if robots:
            self.checkpoints.mkdir(parents=True, exist_ok=True)
        for i in robots:
            self.robot_of[f"agent_{i}"] = i
            self.spawned_at[i] = time.monotonic()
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
            elif m.popen.returncode in NO_RESTART:
                fatal.append(m)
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
        cause = exit_cause(code)
        if m.name in self.killed:
            cause += f" by the run: {self.killed.pop(m.name)}"
        record: dict[str, Any] = {
            "robot": robot, "process": m.name, "pid": m.pid, "exit_code": code,
            "cause": cause, "wall_time_s": wall, "sim_time_s": sim,
            "resumed_from": None, "checkpoint": None, "evaluations_redone": None,
            "restarted_pid": None, "log": None}
        self.records.append(record)
        self._pending[m.name] = record
        r = self.restarts
        self.say(f"{m.name} (pid {m.pid}) {cause} at wall {wall:.1f} s, sim "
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
                    skipped = int(checkpoint.state.scalars.get("interrupted", 0))
                    if self.monitor.has_all_up_to(robot, reported, skipped):
                        resume, label = path, dict(checkpoint.label)
                    else:  # they would never come again: the run could not complete
                        why = (f"the monitor missed some of the {reported} evaluations before "
                               f"its checkpoint")
                        reported = 0
            redone = self.monitor.restarting(robot, reported)
            new = self.group.respawn(m, self.argv(robot, resume), self.restarts.log_name(m))
            self.spawned_at[robot] = time.monotonic()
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
        notes = [f"the run killed {m.name}: {self.killed[m.name]}" for m in dead
                 if m.name in self.killed]
        unmendable = [f"{m.name} is not restarted: {NO_RESTART[m.popen.returncode]}"
                      for m in dead if m.name in self.robot_of
                      and m.popen.returncode in NO_RESTART]
        if unmendable and self.restarts.limit:
            notes += unmendable
        elif self.restarts.limit and any(m.name in self.robot_of for m in dead):
            notes.append(f"the restart budget is spent (--max-restarts {self.restarts.limit}: "
                         f"{self.restarts.used} of {self.restarts.limit} used)")
        return "; ".join(notes)

    def kill_frozen(self, robot: int, why: str) -> bool:
        """SIGKILL `robot`'s agent if this part runs it and it is alive (it then dies like
        any agent: restarted while the budget lasts, else the run ends); whether it did."""
        name = f"agent_{robot}"
        if name not in self.robot_of:
            return False
        member = next((m for m in self.group.members if m.name == name), None)
        if member is None or member.popen.poll() is not None or self.restarts.waiting(member):
            return False
        self.killed[name] = why
        with contextlib.suppress(ProcessLookupError):
            os.kill(member.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            member.popen.wait(timeout=5.0)
        return True


# Wall seconds from an agent's spawn to its watchdog's start-up stage, at most: the
# interpreter, the imports (rclpy, numpy, numba, the learner), its settings and the compiled
# controller loaded from the cache. Measured up to 9 s on a CI machine under load (2 cores,
# the suite's workers beside it); a quiet machine needs 1-2 s.
START_ALLOWANCE = 20.0


class LostWatch:
    """Robots the world reports lost (its status' `lost`) for `timeout` wall seconds while
    their evaluations are not all in: an agent of this part that is still alive is frozen
    or hung and is killed (then restarted or reported like a death); one elsewhere ends the
    run. Says on the terminal what it waits for while a robot is lost."""

    def __init__(self, monitor: Monitor, crew: LocalAgents, timeout: float,
                 say: Callable[[str], None], startup: float = 60.0) -> None:
        self.monitor, self.crew, self.timeout, self.say = monitor, crew, timeout, say
        # An agent of this part just (re)started is not judged before it could have started:
        # until its first command its robot is lost. Its own watchdog bounds its start-up
        # stage (`startup` = its watchdog_timeout), which begins once the interpreter is up,
        # its modules are imported and its settings are read: START_ALLOWANCE more. Once
        # its robot has been seen driven (not lost) since that start, the grace is over: an
        # agent that froze after it came up is judged by lost_timeout alone.
        self.startup = startup + START_ALLOWANCE
        self.since: dict[int, float] = {}  # robot -> when it was first seen lost, while it is
        self.driven: dict[int, float] = {}  # robot -> the start of the agent seen driving it

    def lost(self) -> set[int]:
        text = self.monitor.status.get("lost", "none")
        return set() if text in ("", "none") else {int(t) for t in text.split(",")}

    def check(self) -> str:
        """A report that ends the run, or ""."""
        if not self.timeout:
            return ""
        now = time.monotonic()
        reported = self.lost()
        for robot, start in self.crew.spawned_at.items():
            if robot not in reported:
                self.driven[robot] = start
        lost = {r for r in reported if not self.monitor.robot_complete(r)}
        for robot in set(self.since) - lost:
            del self.since[robot]
        for robot in sorted(lost - set(self.since)):
            self.since[robot] = now
            self.say(f"robot {robot} is lost (the world has no live agent for it): waiting up "
                     f"to lost_timeout = {self.timeout:g} s for it to come back")
        for robot, since in sorted(self.since.items()):
            spawned = self.crew.spawned_at.get(robot)
            if spawned is not None and self.driven.get(robot) != spawned:  # still starting
                since = max(since, spawned + self.startup)
            if now - since < self.timeout:
                continue
            del self.since[robot]
            why = (f"its robot was lost for {self.timeout:g} s (lost_timeout) while the process "
                   f"lived: frozen or hung")
            if self.crew.kill_frozen(robot, why):
                self.say(f"agent_{robot} {why}: killed")
                continue
            return (f"robot {robot} was lost for over lost_timeout = {self.timeout:g} s and did "
                    f"not come back (its agent, run elsewhere, is frozen, hung, cut off or "
                    f"gone), so the run was stopped: it cannot complete without it")
        return ""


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


class PartRefused(Exception):
    """This part starts nothing: `refused` (its settings are not its world part's, or its
    robots are driven already: exit code 2), or no world part came (a failed run)."""

    def __init__(self, message: str, refused: bool) -> None:
        super().__init__(message)
        self.refused = refused


def _check_agents_part(monitor: Monitor, part: RunPart, robots: list[int],
                       config: dict[str, Any], fp: dict[str, Any],
                       stop_asked: Callable[[], bool], say: Callable[[str], None]) -> None:
    """Before an agents part starts any agent: its world part is there with the same run
    fingerprint, and none of its robots is driven by a live agent already."""
    from swarm_ros.liveliness import live_writers
    from swarm_ros.topics import alive_topic

    timeout = float(config["server"]["startup_timeout"])
    say(f"waiting up to startup_timeout = {timeout:g} s for the world part's fingerprint on "
        f"ROS domain {part.domain}")
    line = wait_for_world(monitor.node, monitor.spin, fp, timeout, stop_asked)
    if line:
        raise PartRefused(line, refused="differ" in line)
    try:
        driven = live_writers(monitor.node, [alive_topic(i) for i in robots])
    except RuntimeError as exc:  # the watch could not look: the world refuses duplicates too
        say(f"no check for agents already driving these robots: {exc}")
        driven = {}
    if driven:
        taken = "; ".join(f"robot {t.split('/')[1].split('_')[1]} by {', '.join(names)}"
                          for t, names in driven.items())
        raise PartRefused(f"robots of --robot-ids are driven already on ROS domain "
                          f"{part.domain}: {taken}: give this part other --robot-ids",
                          refused=True)


def start_part(spec: RunSpec, out: Path, config: dict[str, Any], part: RunPart,
               group: ProcessGroup, crew: LocalAgents, monitor: Monitor,
               stop_asked: Callable[[], bool], say: Callable[[str], None],
               fp: dict[str, Any] | None = None) -> None:
    """Start this part's processes: the recorder, the world and the agents, as it has them.

    A world part (or a whole run) first publishes the run's fingerprint `fp`; an agents part
    first checks it (`_check_agents_part`) and raises PartRefused, starting nothing."""
    if fp is not None and part.name != "agents":
        crew.fingerprint_pub = publish(monitor.node, fp)  # kept while the run lasts
    if fp is not None and part.name == "agents":
        _check_agents_part(monitor, part, part.agents(spec.robots), config, fp, stop_asked, say)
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
