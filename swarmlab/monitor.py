"""The run's monitor: follows Evaluations and personal bests over ROS, and sums them up.

It runs inside `./swarm run` on the run's domain, in a context of its own, so one process can
monitor several runs one after the other (tests do).

An agent restarted from a checkpoint publishes again the evaluations it had reported after
that checkpoint, from the id after the checkpoint's on (an agent numbers its evaluations 1,
2, ... and never goes back, so an id at or below one received is such a re-run): the
monitor drops what its predecessor reported after the checkpoint (`restarting`, told by the
supervisor; else from that id on), counts them
(`evaluations_redone`), and keeps the new ones, so counts, completion and results are those
of the evaluations run. The ids of the two runs need not match: one the restarted agent
found interrupted is run again under the next id (`evaluations_interrupted`).
A personal best is counted only if it is well formed (`best_problem`: the channel of its
topic, the learner's dimension, finite, its iteration within the run); the others are
dropped and counted (`bests_rejected`).
"""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from swarm_msgs.msg import Evaluation, ParticleBest

from robot_agent.core.learner import SharedBest, best_limits, best_problem, learner
from swarm_ros.topics import QOS, STATUS, endpoint_node, evaluation_topic, particle_topic
from swarmlab.bag.series import skipped_ids

__all__ = ["Monitor", "Progress"]


class Monitor:
    """Follows the Evaluations of `robot_ids` (default every robot), the personal bests and
    the world's status on `domain`; `complete()` once those robots' evaluations are in."""

    def __init__(self, algorithm: str, robots: int, config: dict[str, Any], domain: int,
                 robot_ids: Sequence[int] | None = None) -> None:
        self.algorithm, self.robots, self.config = algorithm, robots, config
        self.spec = learner(algorithm)
        self.settings = self.spec.settings_from(config["learner"])
        self.expected = config["expected_evaluations"]
        self.robot_ids = list(range(robots)) if robot_ids is None else list(robot_ids)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("run_monitor", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.evaluations: list[list[Evaluation]] = [[] for _ in range(robots)]
        # Per robot: (kind, evaluation id) -> its place in `evaluations[robot]`.
        self.redone = [0] * robots  # evaluations received again (from a restarted agent)
        # Robot -> the last evaluation id of the checkpoint its restarted agent resumes from.
        self.restart_floor: dict[int, int] = {}
        self.bests: dict[int, dict[int, float]] = defaultdict(dict)  # iteration -> particle
        self.status: dict[str, str] = {}
        self.statuses = 0  # world statuses received
        self.taken = 0  # messages taken by the callbacks below (`spin`)
        self._evaluation_subs = {
            i: self.node.create_subscription(Evaluation, evaluation_topic(i),
                                             partial(self._on_evaluation, i), QOS)
            for i in self.robot_ids}
        self.best_limits = best_limits(self.settings)
        self.rejected_bests = 0  # malformed bests heard, not counted (`best_problem`)
        for j in range(self.spec.channels(self.settings)):
            self.node.create_subscription(ParticleBest, particle_topic(j),
                                          partial(self._on_best, j), QOS)
        self.node.create_subscription(DiagnosticStatus, STATUS, self._on_status, 10)

    def _on_evaluation(self, robot: int, msg: Evaluation) -> None:
        self.taken += 1
        records = self.evaluations[robot]
        k = int(msg.evaluation)
        floor = self.restart_floor.pop(robot, None)  # the first report since a restart
        if floor is not None or (records and k <= int(records[-1].evaluation)):
            # A restarted agent runs again what its predecessor reported after the checkpoint
            # (`restarting`; without one, from this id on): superseded, counted once, as run
            # again. Also when its first id is past the last received (it found the first
            # one after the checkpoint interrupted and ran it again under the next id).
            cut = min(k - 1 if floor is None else floor, k - 1)
            kept = [e for e in records if int(e.evaluation) <= cut]
            self.redone[robot] += len(records) - len(kept)
            records[:] = kept
        records.append(msg)

    def _on_best(self, channel: int, msg: ParticleBest) -> None:
        self.taken += 1
        best = SharedBest(int(msg.particle), int(msg.iteration),
                          np.asarray(msg.position, dtype=np.float64), float(msg.fitness),
                          int(msg.evaluations))
        if best_problem(best, (channel,), **self.best_limits) is not None:
            self.rejected_bests += 1  # garbage never counts as an iteration
            return
        self.bests[msg.iteration][msg.particle] = msg.fitness

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.taken += 1
        self.status = {kv.key: kv.value for kv in msg.values}
        self.statuses += 1

    def spin(self, seconds: float) -> None:
        """Wait up to `seconds` for messages, then take whatever else is ready: turns of the
        executor while the last one took a message (at most 100), not 100 turns whatever
        came (each turn builds a wait set: 500 empty turns a second were a tenth of a core
        for the whole of a run)."""
        self.executor.spin_once(timeout_sec=seconds)
        for _ in range(100):
            taken = self.taken
            self.executor.spin_once(timeout_sec=0)
            if self.taken == taken:
                break

    def next_status(self, timeout: float) -> bool:
        """Wait (up to `timeout` wall s) for a status of the world published from now on
        (it publishes one a second while it steps): its counts then hold everything the
        world did so far. Whether one came."""
        seen, deadline = self.statuses, time.monotonic() + timeout
        while self.statuses == seen and time.monotonic() < deadline:
            self.spin(min(0.1, max(0.0, deadline - time.monotonic())))
        return self.statuses > seen

    def complete(self) -> bool:
        """Every followed robot has its expected evaluations (each counted once)."""
        return all(self.robot_complete(i) for i in self.robot_ids)

    def robot_complete(self, robot: int) -> bool:
        return len(self.evaluations[robot]) >= self.expected[robot]

    def matched(self, robots: Sequence[int]) -> bool:
        """Whether an Evaluation publisher of each of `robots` is matched (from then on,
        every Evaluation it publishes reaches this monitor, even if it dies right after)."""
        return all(self._evaluation_subs[i].get_publisher_count() > 0 for i in robots)

    def evaluation_readers(self, robot: int) -> list[str]:
        """The nodes (full names, one per reader, this monitor's own included) that the graph
        shows reading `robot`'s Evaluations: on a part's host, the run's other monitor and
        recorder too, once discovered."""
        infos = self.node.get_subscriptions_info_by_topic(evaluation_topic(robot))
        names = [endpoint_node(i) for i in infos]
        return sorted(n for n in names if "_UNKNOWN_" not in n)

    def has_all_up_to(self, robot: int, evaluation: int, skipped: int = 0) -> bool:
        """Whether every one of `robot`'s evaluations with ids 1..`evaluation` is in, but for
        `skipped` ids that were never reported (an interrupted evaluation runs again under a
        new id)."""
        have = sum(int(e.evaluation) <= evaluation for e in self.evaluations[robot])
        return have >= evaluation - skipped

    def restarting(self, robot: int, reported: int) -> int:
        """`robot`'s agent is restarted from a checkpoint that had reported evaluations up to
        id `reported` (0: from scratch): what it reports again supersedes every evaluation
        received after that id (its ids may differ from its predecessor's where it finds one
        interrupted). How many of those have been received so far."""
        self.restart_floor[robot] = reported
        return self.reported_after(robot, reported)

    def reported_after(self, robot: int, evaluation: int) -> int:
        """How many of `robot`'s evaluations received so far have an id above `evaluation`."""
        return sum(int(e.evaluation) > evaluation for e in self.evaluations[robot])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # --- progress ---------------------------------------------------------------------------
    def sim_time(self) -> float:
        """Simulated seconds so far: the world's last status or the latest evaluation's end."""
        ends = [e[-1].end.sec + e[-1].end.nanosec * 1e-9 for e in self.evaluations if e]
        return max([float(self.status.get("time", 0.0)), *ends])

    def received(self) -> int:
        """Evaluations of the followed robots received so far (each counted once)."""
        return sum(len(self.evaluations[i]) for i in self.robot_ids)

    def progress_line(self, wall: float) -> str:
        done = self.received()
        total = sum(self.expected[i] for i in self.robot_ids)
        sim = self.sim_time()
        rtf = sim / wall if wall > 0 else 0.0
        if self.spec.scoring.curve == "shared-best":
            channels = self.spec.channels(self.settings)
            iterations = getattr(self.settings, "iterations", "?")
            finished = [t for t in sorted(self.bests) if len(self.bests[t]) == channels]
            best = max(self.bests[finished[-1]].values()) if finished else math.nan
            head = (f"iteration {len(finished)}/{iterations}  best fitness {best:.3f}")
        else:
            followed = [self.evaluations[i] for i in self.robot_ids]
            recent = [e[-1].fitness for e in followed if e]
            episode = min((len(e) for e in followed), default=0)
            head = (f"evaluation {episode}/{self.expected[0]}  mean fitness "
                    f"{np.mean(recent) if recent else math.nan:.3f}")
        return (f"{head}  evaluations {done}/{total}  sim {sim:.0f} s  wall {wall:.0f} s  "
                f"x{rtf:.1f} real time")

    # --- result -----------------------------------------------------------------------------
    def result(self, config: dict[str, Any], wall: float) -> dict[str, Any]:
        """What the run did, for result.json; also of a run stopped part way.

        A partial run keeps every evaluation that arrived: PSO's iterations with the number of
        particles reported, Q-learning's episodes up to the furthest robot (`per_robot` is None
        for a robot not there yet, `mean_reward` over those that are). `final` is over what
        arrived of the final tests / final window (`n` of `expected_n`); its `mean` and `std`
        are None when nothing did, and `per_robot` is None for a robot without any.
        """
        world, agent = config["world"], config["agent"]
        t_e = agent["evaluation_steps"] * world["control_period"]
        out: dict[str, Any] = {"algorithm": self.algorithm, "robots": self.robots,
                               "config": config}
        if self.spec.scoring.curve == "shared-best":
            out["iterations"] = self._shared_best_curve(t_e)
            channels = self.spec.channels(self.settings)
            out["iterations_completed"] = sum(len(b) == channels for b in self.bests.values())
            best = [e for ev in self.evaluations for e in ev if e.kind == "final"]
            out["best_position"] = list(best[0].position) if best else []
        counts = [len(e) for e in self.evaluations]
        if self.spec.scoring.curve == "mean":  # one row per evaluation index: the robots' fitness
            rows = []
            for k in range(max(counts, default=0)):
                per = [float(ev[k].fitness) if k < len(ev) else None for ev in self.evaluations]
                got = [v for v in per if v is not None]
                rows.append({"episode": k, "mean_reward": float(np.mean(got)),
                             "per_robot": per})
            out["episodes"] = rows
            out["episodes_completed"] = min(counts, default=0)
        final = self.spec.scoring.final(self.evaluations, self.settings, self.expected)
        per_robot = [self.spec.scoring.final([ev], self.settings, [n]).values
                     for ev, n in zip(self.evaluations, self.expected, strict=True)]
        values = final.values
        what = final.what + (f"; partial: {len(values)} of {final.expected_n}"
                             if final.partial else "")
        out["final"] = {"mean": float(np.mean(values)) if values else None,
                        "std": float(np.std(values)) if values else None,
                        "n": len(values), "expected_n": final.expected_n,
                        "per_robot": [float(np.mean(fs)) if fs else None for fs in per_robot],
                        "what": what}
        sim = self.sim_time()
        out.update({"wall_time_s": wall, "sim_time_s": sim,
                    "real_time_factor": sim / wall if wall > 0 else None,
                    "missed_commands": int(self.status.get("misses", 0)),
                    "misses_per_robot": [int(self.status.get(f"misses_robot_{i}", 0))
                                         for i in range(self.robots)],
                    "rejected_commands": {k[len("rejected_"):]: int(v)
                                          for k, v in self.status.items()
                                          if k.startswith("rejected_")},
                    "evaluations_received": [len(e) for e in self.evaluations],
                    # Ids never reported: evaluations interrupted (the robot froze or was
                    # parked part way) and run again under a new id, not scored.
                    "evaluations_interrupted": [skipped_ids(e.evaluation for e in ev)
                                                for ev in self.evaluations],
                    "bests_rejected": self.rejected_bests,
                    "evaluations_expected": [int(n) for n in self.expected],
                    # The world's counts: robots lost (their agent gone) and taken back.
                    "robots_lost": [int(self.status.get(f"lost_robot_{i}", 0))
                                    for i in range(self.robots)],
                    "robots_returned": [int(self.status.get(f"returned_robot_{i}", 0))
                                        for i in range(self.robots)]})
        return out

    def _shared_best_curve(self, t_e: float) -> list[dict[str, Any]]:
        # Each channel's individual is evaluated 1 + reevaluations times per iteration.
        p = self.spec.channels(self.settings)
        n_re = int(getattr(self.settings, "reevaluations", 0))
        per_robot = math.ceil(p / self.robots)
        curve = []
        for t in sorted(self.bests):
            fitness = self.bests[t]
            if not fitness:
                continue
            curve.append({
                "iteration": t, "best_fitness": max(fitness.values()),
                "particles_reported": len(fitness),
                "evaluation_time_s": t_e * p * (n_re + 1) * (t + 1),
                "wall_clock_evaluation_time_s": t_e * per_robot * (n_re + 1) * (t + 1)})
        return curve


class Progress:
    """One status line on stderr: rewritten in place on a terminal, every 10 s otherwise.

    A stderr that is gone (the terminal hung up, the reader of the pipe left) turns it off
    instead of raising: the run must still stop cleanly and write result.json."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.last = -math.inf

    def show(self, line: str) -> None:
        import time

        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            if now - self.last >= 0.2:
                self._write("\r\033[K" + line)
                self.last = now
        elif now - self.last >= 10.0:
            self._write(line + "\n")
            self.last = now

    def done(self, line: str) -> None:
        if not self.enabled:
            return
        self._write(("\r\033[K" if self.tty else "") + line + "\n")

    def note(self, line: str) -> None:
        """A line of its own (e.g. a restart), also without the progress bar (--quiet); the
        bar, if any, is redrawn on its next update."""
        try:
            sys.stderr.write(("\r\033[K" if self.tty and self.enabled else "") + line + "\n")
            sys.stderr.flush()
        except OSError:
            self.enabled = False
        self.last = -math.inf

    def _write(self, text: str) -> None:
        try:
            sys.stderr.write(text)
            sys.stderr.flush()
        except OSError:
            self.enabled = False
