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
A death is reported with the end of the process's output, kept in memory (`TeeGroup`), so
the reason reaches the user even when its log cannot be written; a run folder that cannot be
written ends the run with one line (`RunFolderError`), never a traceback.

Agents checkpoint into `RUN/checkpoints`. With `--max-restarts N`, a dead agent is restarted
from its last checkpoint (`LocalAgents`), N times in all, and the run goes on; result.json
lists the restarts. A run may also be split over hosts (`RunPart`): `--part world` starts
the world, the recorder and the monitor, `--part agents --robot-ids I,J` some of the agents,
each part with its own run folder, all on the `--domain` that every host is given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import yaml

from swarm_common.config import ConfigError
from swarmlab import provenance
from swarmlab.fingerprint import fingerprint
from swarmlab.monitor import Monitor, Progress
from swarmlab.output import RunLog, TeeGroup, death_report, write_error
from swarmlab.parts import (
    LocalAgents,
    LostWatch,
    PartRefused,
    agents_result,
    start_part,
    write_pids,
)
from swarmlab.procs import DomainBusy, DomainLease, ros_environment
from swarmlab.spec import (
    RunPart,
    RunSpec,
    add_run_arguments,
    check,
    default_out,
    part_from_args,
    run_folder,
    run_key,
    spec_from_args,
)
from swarmlab.waiting import StallWatch

__all__ = ["LocalAgents", "RunFailed", "RunFolderError", "RunInterrupted", "RunLog", "RunPart",
           "RunRefused", "RunSpec", "StopSignals", "add_run_arguments", "check", "default_out",
           "execute", "number_text", "part_from_args", "run_from_args", "spec_from_args",
           "summary", "tell"]

# An agents part whose evaluations are all in: how long its agents may take to exit.
_EXIT_GRACE = 15.0  # s
STATUS_WAIT = 2.5  # s after completion for a fresh world status (its final counts)


class RunFailed(RuntimeError):
    """A process of the run died or the run was interrupted; the message says which.

    `result` is what was written to result.json (None if the run never started)."""

    def __init__(self, message: str, result: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.result = result


class RunFolderError(RunFailed):
    """The run folder could not be written (a one-line message); `started`: whether any
    process of the run had been started (they are all gone by now)."""

    def __init__(self, message: str, started: bool) -> None:
        super().__init__(message)
        self.started = started


class RunRefused(RunFailed):
    """This part of a run refused to start (its world part's settings differ, or its
    robots are driven already): nothing of it was started."""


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


def execute(spec: RunSpec, out: Path, progress: bool = True,
            config: dict[str, Any] | None = None, part: RunPart | None = None) -> dict[str, Any]:
    """Run `spec` (the `part` of it started here, default all) to the end; write and return
    result.json's content.

    Raises DomainBusy (before anything is written or started) if `part.domain` is held by
    another run on this host, RunInterrupted after SIGINT, SIGTERM or SIGHUP (when called
    from the main thread), RunFailed if a process died (beyond `part.max_restarts`, for
    agents) or did not stop cleanly; result.json is written in every case, once every
    process of the run is gone, unless the run folder cannot be written: RunFolderError.
    """
    groups: list[TeeGroup] = []
    try:
        return _execute(spec, out, progress, config, part, groups)
    except OSError as exc:  # by now every process of the run is gone
        started = any(g.members or g.ended for g in groups)
        raise RunFolderError(write_error(out, exc), started) from None


def _execute(spec: RunSpec, out: Path, progress: bool, config: dict[str, Any] | None,
             part: RunPart | None, groups: list[TeeGroup]) -> dict[str, Any]:
    config = config or check(spec)
    part = part or RunPart()
    agents = part.agents(spec.robots)
    run_id = out.name
    report = ""
    # Signals first, the lease inside: it is released only after every child is gone.
    with StopSignals() as signals:
        try:
            lease = DomainLease() if part.domain is None else \
                DomainLease.join(part.domain, run_key(spec, config))
        except DomainBusy:
            raise
        except RuntimeError as exc:  # every domain id is leased
            raise DomainBusy(str(exc)) from None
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
            group = TeeGroup(env=env, log_dir=out / "logs", lease=lease)
            groups.append(group)
            monitor = Monitor(spec.algorithm, spec.robots, config, lease.domain,
                              robot_ids=agents if part.name == "agents" else None)
            bar = Progress(enabled=progress)

            def say(text: str) -> None:
                bar.note(text)
                log.write(text)

            crew = LocalAgents(spec, out, group, monitor, part, say)
            lost_watch = LostWatch(monitor, crew, float(config["server"]["lost_timeout"]), say,
                                   float(config["agent"]["watchdog_timeout"]))
            stall = StallWatch(monitor, config, part.name, say)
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
            refused = False  # an agents part that is not of this run's world part
            try:
                try:
                    start_part(spec, out, config, part, group, crew, monitor,
                               lambda: signals.received is not None, say,
                               fingerprint(config, str(info["git_commit"])))
                except PartRefused as exc:  # nothing of this part was started
                    report, refused = str(exc), exc.refused
                complete_since: float | None = None
                while not report:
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
                        report = death_report(dead, group, crew.budget_note(dead))
                        break
                    report = lost_watch.check()
                    if report:
                        break
                    stall.check()
                    if crew.restart_due():
                        write_pids(out, group)
                    line = monitor.progress_line(time.monotonic() - t0)
                    bar.show(line)
                    log.progress(monitor.received(), line)
                wall = time.monotonic() - t0
                bar.done(monitor.progress_line(wall))
                log.write(monitor.progress_line(wall))
                if not report and interrupted is None:
                    # A status from now on: its counts (rejected commands, conflicts) cover
                    # the run's last steps; the last one before completion may be 1 s old,
                    # most of a short run (an intruder's 412 refused commands were missed).
                    if not monitor.next_status(STATUS_WAIT):
                        log.write(f"no world status within {STATUS_WAIT:g} s after completion: "
                                  "the world's counts are from its last one before")
            finally:
                # Also on an unexpected error; it propagates once every child is gone.
                codes = group.stop()
                group.close()
                monitor.close()
            not_restarted = crew.cancel_pending()  # dead agents of a run that is complete
            bad = {k: v for k, v in codes.items() if v not in (0, -2) and k not in not_restarted}
            from swarm_ros.topics import evaluation_topic
            from swarmlab.bag.record import recording_report

            shutdown = ""
            if not report and interrupted is None and bad:
                closed = bool(spec.record) and part.name != "agents" and \
                    recording_report(out / "bag").get("closed") is True
                shutdown = lenient_shutdown(bad, set(crew.robot_of), closed)
                if shutdown:
                    say(shutdown)
                else:
                    report = f"processes did not stop cleanly: {bad} (logs in {out / 'logs'})"
            # Still inside StopSignals: a late signal cannot cut result.json short.
            status = ("interrupted" if interrupted is not None else "refused" if refused
                      else "failed" if report else "completed")
            done = (agents_result(monitor, spec, config, wall, agents)
                    if part.name == "agents" else monitor.result(config, wall))
            result = {"status": status, **done}
            if interrupted is not None:
                result["signal"] = interrupted.name
            if report:
                result["report"] = report
            if shutdown:
                result["shutdown"] = shutdown
            result.update(_incidents(monitor.status))
            # The bag against what the monitor received: every Evaluation in it.
            received = {evaluation_topic(i): n
                        for i, n in enumerate(done.get("evaluations_received") or [])}
            result.update({
                "run_id": run_id, "seed": spec.seed, "git_commit": info["git_commit"],
                "out": str(out), "part": part.name, "domain": lease.domain,
                "discovery": part.discovery,
                "bag": str(out / "bag") if spec.record and part.name != "agents" else None,
                # What the record misses (steps the recorder lost, bytes it did not write).
                "record": recording_report(out / "bag", received)
                if spec.record and part.name != "agents" else None,
                "max_restarts": part.max_restarts, "restarts": crew.records,
                # Evaluations received again: run anew by restarted agents (deduplicated).
                "evaluations_redone": sum(monitor.redone), "exit_codes": codes})
            result = _finite(result)
            where = f"results so far: {out / 'result.json'}"
            try:
                (out / "result.json").write_text(json.dumps(result, indent=2, allow_nan=False))
            except OSError as exc:  # what the run found is still told, on the terminal
                with contextlib.suppress(OSError):  # not a truncated one
                    (out / "result.json").unlink(missing_ok=True)
                where = f"result.json was not saved: {write_error(out, exc)}"
                if not report and interrupted is None:
                    report = "\n".join(s for s in summary(result).splitlines()
                                       if not s.startswith("results:"))
            if interrupted is not None:
                ending = (f"interrupted by {interrupted.name}: every process of the run was "
                          f"stopped; {where}")
            elif report:
                ending = f"{report}\n{where}"
            else:
                ending = f"completed; results: {out / 'result.json'}"
            log.write(ending)
    if interrupted is not None:
        raise RunInterrupted(ending, int(interrupted), result)
    if refused:
        raise RunRefused(ending, result)
    if report:
        raise RunFailed(ending, result)
    return result



def lenient_shutdown(bad: dict[str, int], agents: set[str], bag_closed: bool) -> str:
    """The note of a complete run whose processes `bad` (name -> exit code) did not exit
    cleanly at the end, if the run keeps its results; "" if it failed.

    A world or agent killed at the end (SIGTERM or SIGKILL after ignoring SIGINT) leaves the
    results complete (every Evaluation is in); so does a recorder killed after it closed its
    bag (`bag_closed`: its recording.json says so; seen on a loaded machine, slow in DDS
    teardown). A recorder killed before may have left its bag unclosed, and any other exit
    code is a real failure."""
    killed = {k: v for k, v in bad.items() if v in (-signal.SIGTERM, -signal.SIGKILL)
              and (k == "world" or k in agents or (k == "recorder" and bag_closed))}
    if not killed or len(killed) != len(bad):
        return ""
    how = ", ".join(f"{k} ({signal.Signals(-v).name})" for k, v in killed.items())
    return (f"{how}: did not stop on SIGINT at the end and had to be killed; the results "
            f"are complete" + ("; the bag was closed first" if "recorder" in killed else ""))


def _incidents(status: dict[str, str]) -> dict[str, Any]:
    """What the world refused or noticed (its last status): counts by reason, and the nodes
    that published on a robot's command topic without being its agent."""
    counts = {k.removeprefix("incidents_"): int(v) for k, v in status.items()
              if k.startswith("incidents_")}
    intruders = [n for n in status.get("intruders", "none").split(",") if n and n != "none"]
    return {"incidents": counts, "intruders": intruders}


def _finite(value: Any) -> Any:
    """`value` with every NaN or infinity replaced by None (null: strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def number_text(value: float | None) -> str:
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
    lines = [f"final performance: {number_text(final['mean'])} +- {number_text(final['std'])} "
             f"(n = {final['n']}, {final['what']})",
             f"wall time {result['wall_time_s']:.0f} s, simulated {result['sim_time_s']:.0f} s "
             f"(real-time factor {result['real_time_factor'] or 0.0:.1f}), missed commands "
             f"{result['missed_commands']}{again}",
             f"results: {result['out']}/result.json"]
    if result.get("bag"):
        from swarmlab.bag.record import record_warning

        lines.append(f"bag:     {result['bag']}  (./swarm bag info {result['bag']})")
        if warning := record_warning(result.get("record") or {}):
            lines.append(warning)
    foreign = {k: v for k, v in (result.get("incidents") or {}).items()
               if k in ("intruder", "conflict", "world_rival")}
    if foreign or result.get("intruders"):
        lines.append(f"warning: other participants on the run's topics: "
                     f"{', '.join(result.get('intruders') or []) or 'unnamed'} ({foreign}); "
                     f"./swarm bag rescore tells whether they moved the robots")
    return "\n".join(lines)


def run_from_args(args: argparse.Namespace) -> int:
    """`./swarm run`: 0 completed, 1 failed, 2 refused before any process started (one line
    on stderr), 128 + N stopped by signal N."""
    try:
        spec = spec_from_args(args)
        config = check(spec)
        part = part_from_args(args)
        out = run_folder(args.out, spec, part)
    except ConfigError as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 2
    try:
        result = execute(spec, out, progress=not args.quiet, config=config, part=part)
    except DomainBusy as exc:
        print(f"./swarm run: {exc}", file=sys.stderr)
        return 2
    except RunFolderError as exc:
        tell(f"./swarm run: {exc}", sys.stderr)
        return 1 if exc.started else 2
    except RunInterrupted as exc:
        tell(f"./swarm run: {exc}", sys.stderr)
        return 128 + exc.signum  # the shells' convention: 130 SIGINT, 143 SIGTERM, 129 SIGHUP
    except RunRefused as exc:
        tell(f"./swarm run: {exc}", sys.stderr)
        return 2
    except RunFailed as exc:
        tell(f"./swarm run: {exc}", sys.stderr)
        return 1
    tell(summary(result), sys.stdout)
    return 0


def tell(text: str, stream: Any) -> None:
    """Print `text`; a terminal that hung up (SIGHUP's usual cause) is not an error here."""
    try:
        print(text, file=stream, flush=True)
    except OSError:
        pass
