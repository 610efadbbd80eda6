"""Lockstep throughput of the world server against the transport limit, in the same run.

    ./swarm bench lockstep [--steps 3000] [--robots 1 4] [--repeats 3] [--viewer]

For each robot count: (a) a bare rclpy ping-pong between one process and N trivial agents,
(b) the PyBullet world server with the same N trivial agents (nobody else listening, as in
a run without a recorder). Each system runs on a ROS domain of its own, `--repeats` times,
alternating with the other, so that a burst of load from other jobs hits both alike. Prints
the median steps/s of both, the median of the per-pair ratios (world / ping-pong), the best
of each, and the CPU per step of the server and of the agents (all of them together).

With --waits it compares, in the ping-pong's hub (the world's place in the loop), the ways
to wait for the answers: the lockstep loops' `Waiter` against rclpy's public EventsExecutor
(and its SingleThreadedExecutor), run alternately, and prints each one's median steps/s and
its ratio to the Waiter's.

With --viewer it compares instead the world alone with the world watched by a live viewer
(`./swarm view`, with a WebSocket client subscribed to every channel it serves), in pairs
run alternately, and prints the ratio (watched / alone) and the viewer's CPU per step.

`measure()` is also what `benchmarks.scaling` uses.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from swarmlab.procs import DomainLease, ProcessGroup, ros_environment

__all__ = ["Measurement", "measure", "pingpong_argv", "world_argv"]

_TICK = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Measurement:
    """One lockstep run: steps/s seen by agent 0 between its 10th and last scan, and the CPU
    (user + system, every thread) the server and the agents used in that window, per step."""

    steps_per_s: float
    server_cpu_per_step: float  # s
    agents_cpu_per_step: float  # s, all agents together
    viewer_cpu_per_step: float = 0.0  # s, the live viewer's (when watched)


def _cpu(pid: int) -> float:
    """utime + stime of every thread of `pid`, in s (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return 0.0
    fields = data[data.rindex(b")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


class _Sampler(threading.Thread):
    """Samples (time, CPU of each pid) every `period` s until stopped."""

    def __init__(self, pids: list[int], period: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.pids, self.period = pids, period
        self.samples: list[tuple[float, list[float]]] = []
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            self.samples.append((time.monotonic(), [_cpu(p) for p in self.pids]))
            self._done.wait(self.period)

    def stop(self) -> None:
        self._done.set()
        self.join()
        self.samples.append((time.monotonic(), [_cpu(p) for p in self.pids]))

    def at(self, t: float) -> list[float]:
        """Each pid's CPU at time `t`, interpolated between the samples around it."""
        before = max((s for s in self.samples if s[0] <= t), default=self.samples[0],
                     key=lambda s: s[0])
        after = min((s for s in self.samples if s[0] >= t), default=self.samples[-1],
                    key=lambda s: s[0])
        if after[0] <= before[0]:
            return list(before[1])
        f = (t - before[0]) / (after[0] - before[0])
        return [a + f * (b - a) for a, b in zip(before[1], after[1], strict=True)]


def world_argv(robots: int, steps: int, *settings: str) -> list[str]:
    """The world server for `steps` steps; `settings` are more KEY=VALUE for --set."""
    extra = [a for kv in settings for a in ("--set", kv)]
    return ["sim_server", "--robots", str(robots), "--seed", "1", "--set",
            f"max_steps={steps + 20}", *extra]


def pingpong_argv(robots: int, steps: int, wait: str = "executor") -> list[str]:
    return ["benchmarks.pingpong", "--robots", str(robots), "--steps", str(steps + 20),
            "--wait", wait]


def measure(server: list[str], robots: int, steps: int, timeout: float = 600.0,
            viewer: bool = False) -> Measurement:
    """Run `server` (argv of `python -m`) with `robots` scripted agents for `steps` steps;
    with `viewer`, a live viewer watched by a WebSocket client too (both started first, so
    that the viewer is there by the time the agents are)."""
    with DomainLease() as lease, tempfile.TemporaryDirectory() as logs:
        group = ProcessGroup(env=ros_environment(lease.domain), log_dir=Path(logs))
        watcher: _Watcher | None = None
        try:
            if viewer:
                watcher = _Watcher(group, robots)
            srv = group.spawn("server", server)
            agents = [group.spawn(f"agent_{i}", ["robot_agent.scripted", "--robot", str(i),
                                                 "--left", "0.5", "--right", "0.4",
                                                 "--steps", str(steps)], capture=True)
                      for i in range(robots)]
            sampler = _Sampler([srv.pid, *(a.pid for a in agents)])
            sampler.start()
            out = agents[0].popen.stdout
            assert out is not None
            deadline = time.monotonic() + timeout
            while True:  # its one line: the rate, printed as it answers its last step
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(f"agent 0 gave no rate within {timeout} s")
                if srv.popen.poll() is not None and srv.log_path is not None:
                    tail = srv.log_path.read_text(errors="replace").strip().splitlines()[-3:]
                    raise RuntimeError(f"{' '.join(server)} exited with code "
                                       f"{srv.popen.returncode}: {' | '.join(tail)}")
                if select.select([out], [], [], min(left, 0.5))[0]:
                    line = out.readline()
                    if not line:
                        raise RuntimeError("agent 0 exited without a rate")
                    if line.strip():
                        break
            end = time.monotonic()
            sampler.stop()
            rate = float(json.loads(line.decode())["steps_per_s"])
            start = end - (steps - 10) / rate
            cpu = [b - a for a, b in zip(sampler.at(start), sampler.at(end), strict=True)]
            n = steps - 10
            viewer_cpu = 0.0
            if watcher is not None:
                viewer_cpu = watcher.cpu_between(start, end) / n
                if not watcher.received:
                    raise RuntimeError("the viewer's client received no frame")
            return Measurement(rate, cpu[0] / n, sum(cpu[1:]) / n, viewer_cpu)
        finally:
            if watcher is not None:
                watcher.close()
            group.stop()


class _Watcher:
    """A live viewer (`swarmlab view`) and a WebSocket client subscribed to all it serves."""

    def __init__(self, group: ProcessGroup, robots: int) -> None:
        import re

        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        self.view = group.spawn("view", ["swarmlab", "view", "--port", "0", "--no-page",
                                         "--robots", str(robots), "--arena-size", "1"])
        assert self.view.log_path is not None
        deadline = time.monotonic() + 60
        port = None
        while port is None:
            if time.monotonic() > deadline or self.view.popen.poll() is not None:
                raise RuntimeError(f"the viewer did not start: {self.view.log_path.read_text()}")
            found = re.search(r"ws://[\d.]+:(\d+)", self.view.log_path.read_text())
            port = int(found.group(1)) if found else None
            time.sleep(0.05)
        self.ws = connect(f"ws://127.0.0.1:{port}",
                          subprotocols=[Subprotocol("foxglove.sdk.v1")])
        self.received = 0
        self.sampler = _Sampler([self.view.pid])
        self.sampler.start()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            for message in self.ws:
                if isinstance(message, str):
                    msg = json.loads(message)
                    if msg.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.received += 1
        except Exception:  # the connection closed: the measurement is over
            return

    def cpu_between(self, start: float, end: float) -> float:
        self.sampler.stop()
        return self.sampler.at(end)[0] - self.sampler.at(start)[0]

    def close(self) -> None:
        self.ws.close()
        self.thread.join(timeout=5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench lockstep")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--robots", type=int, nargs="+", default=[1, 4])
    p.add_argument("--repeats", type=int, default=3,
                   help="runs of each system per robot count, alternating (default 3)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--viewer", action="store_true",
                       help="compare the world alone with the world watched by a live viewer")
    which.add_argument("--waits", action="store_true",
                       help="compare the Waiter with rclpy's EventsExecutor (and its "
                            "SingleThreadedExecutor) in the ping-pong's hub")
    args = p.parse_args(argv)
    if args.viewer:
        return _viewer_main(args)
    if args.waits:
        return _waits_main(args)
    print(f"{'robots':>6} {'ping-pong steps/s':>18} {'world steps/s':>14} {'ratio':>6} "
          f"{'world robot-steps/s':>20} {'best: pp':>9} {'world':>6} {'ratio':>6} "
          f"{'CPU us/step: world':>19} {'agents':>7} {'(pp server)':>11}")
    for n in args.robots:
        bare: list[Measurement] = []
        world: list[Measurement] = []
        for _ in range(args.repeats):
            bare.append(measure(pingpong_argv(n, args.steps), n, args.steps))
            world.append(measure(world_argv(n, args.steps), n, args.steps))
        ratios = [w.steps_per_s / b.steps_per_s for w, b in zip(world, bare, strict=True)]
        b_med = statistics.median(m.steps_per_s for m in bare)
        w_med = statistics.median(m.steps_per_s for m in world)
        b_best = max(m.steps_per_s for m in bare)
        w_best = max(m.steps_per_s for m in world)
        w_cpu = statistics.median(m.server_cpu_per_step for m in world) * 1e6
        a_cpu = statistics.median(m.agents_cpu_per_step for m in world) * 1e6
        b_cpu = statistics.median(m.server_cpu_per_step for m in bare) * 1e6
        print(f"{n:>6} {b_med:>18.0f} {w_med:>14.0f} {statistics.median(ratios):>6.2f} "
              f"{w_med * n:>20.0f} {b_best:>9.0f} {w_best:>6.0f} {w_best / b_best:>6.2f} "
              f"{w_cpu:>19.0f} {a_cpu:>7.0f} {b_cpu:>11.0f}", flush=True)
        print(f"{'':>6} ratios of the {args.repeats} pairs: "
              f"{', '.join(f'{r:.2f}' for r in ratios)}", flush=True)
    return 0


def _waits_main(args: argparse.Namespace) -> int:
    from benchmarks.pingpong import WAITS

    order = ("waiter", *(w for w in WAITS if w != "waiter"))
    print(f"{'robots':>6} " + " ".join(f"{w + ' steps/s':>17}" for w in order) + " "
          + " ".join(f"{w + '/waiter':>16}" for w in order[1:]))
    for n in args.robots:
        runs: dict[str, list[float]] = {w: [] for w in order}
        for _ in range(args.repeats):
            for wait in order:
                runs[wait].append(measure(pingpong_argv(n, args.steps, wait), n,
                                          args.steps).steps_per_s)
        med = {w: statistics.median(v) for w, v in runs.items()}
        ratios = {w: statistics.median(a / b for a, b in zip(runs[w], runs["waiter"],
                                                             strict=True)) for w in order[1:]}
        print(f"{n:>6} " + " ".join(f"{med[w]:>17.0f}" for w in order) + " "
              + " ".join(f"{ratios[w]:>16.2f}" for w in order[1:]), flush=True)
    return 0


def _viewer_main(args: argparse.Namespace) -> int:
    print(f"{'robots':>6} {'alone steps/s':>14} {'watched steps/s':>16} {'ratio':>6} "
          f"{'viewer CPU us/step':>19}   ratios of the pairs")
    for n in args.robots:
        alone: list[Measurement] = []
        watched: list[Measurement] = []
        for _ in range(args.repeats):
            alone.append(measure(world_argv(n, args.steps), n, args.steps))
            watched.append(measure(world_argv(n, args.steps), n, args.steps, viewer=True))
        ratios = [w.steps_per_s / a.steps_per_s for w, a in zip(watched, alone, strict=True)]
        a_med = statistics.median(m.steps_per_s for m in alone)
        w_med = statistics.median(m.steps_per_s for m in watched)
        v_cpu = statistics.median(m.viewer_cpu_per_step for m in watched) * 1e6
        print(f"{n:>6} {a_med:>14.0f} {w_med:>16.0f} {statistics.median(ratios):>6.2f} "
              f"{v_cpu:>19.1f}   {', '.join(f'{r:.2f}' for r in ratios)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
