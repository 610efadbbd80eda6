"""How the lab scales: the lockstep world with 1-32 robots, the batch engine with 1-65,536 arenas.

    ./swarm bench scaling [--robots 1 2 4 8 16 32] [--robot-steps 6000] [--no-pingpong]
                          [--arenas 1 4 16 ... 65536] [--arena-robots 4] [--plot FILE]
    ./swarm bench scaling --robots 1 4 --robot-steps 2000 --arenas 1 256 65536   # quick look

Lockstep (over ROS, as `./swarm run` runs it): one world server process and one scripted
agent process per robot (`robot_agent.scripted`, fixed speeds: the agents' own learning
cost is left out; see `./swarm bench learners` for it), each robot count on a ROS domain of
its own, max(`--min-steps`, `--robot-steps` / robots) steps. Printed per robot count: the
world's steps/s, real-time factor and robot-steps/s (seen by agent 0 between its 10th and
last scan), the CPU per robot-step of the world process and of all agents together (user +
system, every thread, in that window), and the cores they kept busy; with the ping-pong
(default), the bare rclpy transport shaped like the world (`benchmarks.pingpong`) beside it.
Beyond 4 robots the arena grows to keep the paper's density (4 robots per m^2): the world
refuses more than 19 robots in 1 m x 1 m.

Batch engine (`sim_server.world.batch.BatchWorld`, paper defaults, `--arena-robots` robots
per arena, a Braitenberg avoider driving, new poses every 625 steps): robot-steps/s by wall
clock and per CPU second, the engine's state (its arrays) and the process's peak memory
growth while it steps, each arena count in a fresh process so that the memory figures are
its own.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["BatchPoint", "LockstepPoint", "arena_size", "measure_arenas", "measure_robots"]

ROBOTS = [1, 2, 4, 8, 16, 32]
CONTROL_PERIOD = 0.032  # s, the default: "x real" = simulated s per wall s
ARENAS = [1, 4, 16, 64, 256, 1024, 4096, 16384, 65536]


@dataclass(frozen=True)
class LockstepPoint:
    robots: int
    steps: int
    steps_per_s: float
    world_cpu_us: float  # per robot-step
    agents_cpu_us: float  # per robot-step, all agents together
    pingpong_steps_per_s: float | None = None

    @property
    def robot_steps_per_s(self) -> float:
        return self.steps_per_s * self.robots

    @property
    def cores(self) -> float:
        """Cores kept busy by the world and the agents."""
        return (self.world_cpu_us + self.agents_cpu_us) * 1e-6 * self.robot_steps_per_s


@dataclass(frozen=True)
class BatchPoint:
    arenas: int
    robots: int  # per arena
    steps: int
    robot_steps_per_s: float
    robot_steps_per_cpu_s: float
    state_bytes: int  # the engine's arrays
    peak_bytes: int  # growth of the process's peak resident memory while it steps


def arena_size(robots: int) -> float:
    """The paper's density (4 robots in 1 m x 1 m) for more than 4 robots, its arena for
    fewer (WorldConfig refuses more than 19 robots in 1 m x 1 m)."""
    return round(max(1.0, math.sqrt(robots / 4)), 2)


def measure_robots(robots: int, steps: int, pingpong: bool) -> LockstepPoint:
    from benchmarks.lockstep import measure, pingpong_argv, world_argv

    world = measure(world_argv(robots, steps, f"arena_size={arena_size(robots)}"), robots,
                    steps)
    bare = measure(pingpong_argv(robots, steps), robots, steps).steps_per_s if pingpong \
        else None
    return LockstepPoint(robots, steps, world.steps_per_s,
                         world.server_cpu_per_step / robots * 1e6,
                         world.agents_cpu_per_step / robots * 1e6, bare)


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _one_batch(arenas: int, robots: int, steps: int, warmup: int = 3) -> BatchPoint:
    """Measured in this process (run it fresh: `--batch-one`)."""
    import numpy as np

    from benchmarks.batch_engine import AVOIDER, EVALUATION
    from sim_server.world.batch import BatchWorld
    from sim_server.world.config import WorldConfig

    def wheels(p: np.ndarray) -> np.ndarray:
        vl = AVOIDER[0] + p @ AVOIDER[1:10]
        vr = AVOIDER[10] + p @ AVOIDER[11:20]
        return np.clip(np.stack([vl, vr], axis=-1), -1.0, 1.0)

    config = WorldConfig(robots=robots)
    small = BatchWorld(config, 1, 0)  # compiles or loads the kernels first
    small.step(wheels(small.proximity()))
    del small
    gc.collect()
    try:
        Path("/proc/self/clear_refs").write_text("5")  # reset the peak (VmHWM) to now
    except OSError:
        pass
    base = _status_kib("VmRSS")
    world = BatchWorld(config, arenas, 1)
    everyone = np.ones(arenas, dtype=bool)
    wall = cpu = 0.0
    for k in range(warmup + steps):
        if k and k % EVALUATION == 0:
            world.reset_worlds(everyone)
        w0, c0 = time.perf_counter(), time.process_time()
        p = world.proximity()
        w1, c1 = time.perf_counter(), time.process_time()
        command = wheels(p)  # the controller's time is not the engine's
        w2, c2 = time.perf_counter(), time.process_time()
        world.step(command)
        w3, c3 = time.perf_counter(), time.process_time()
        if k >= warmup:
            wall += (w1 - w0) + (w3 - w2)
            cpu += (c1 - c0) + (c3 - c2)
    peak = max(0, _status_kib("VmHWM") - base) * 1024
    state = sum(v.nbytes for v in vars(world).values() if isinstance(v, np.ndarray)
                and v.base is None)
    n = arenas * robots * steps
    return BatchPoint(arenas, robots, steps, n / wall, n / max(cpu, 1e-9), state, peak)


def measure_arenas(arenas: int, robots: int, budget: float) -> BatchPoint:
    """One arena count in a fresh process."""
    from swarmlab import toolchain

    steps = int(min(2000, max(5, budget // (arenas * robots))))
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.scaling", "--batch-one", str(arenas), str(robots),
         str(steps)], env=toolchain.environment(), cwd=toolchain.ROOT, capture_output=True,
        check=True, timeout=600)
    return BatchPoint(**json.loads(out.stdout.decode().strip().splitlines()[-1]))


def _mib(n: float) -> str:
    return f"{n / 2**20:,.1f}"


def plot(lockstep: list[LockstepPoint], batch: list[BatchPoint], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    if lockstep:
        n = [p.robots for p in lockstep]
        a.plot(n, [p.robot_steps_per_s for p in lockstep], "o-", label="world: robot-steps/s")
        a.plot(n, [p.steps_per_s for p in lockstep], "s--", label="world: steps/s")
        if all(p.pingpong_steps_per_s for p in lockstep):
            a.plot(n, [p.pingpong_steps_per_s * p.robots for p in lockstep],  # type: ignore
                   "^:", color="grey", label="bare ping-pong: robot-steps/s")
        a.set_xscale("log", base=2)
        a.set_yscale("log")
        a.set_xticks(n, [str(k) for k in n])
        a.set_xlabel("robots (one agent process each)")
        a.set_ylabel("per second")
        a.set_title("lockstep world over ROS 2, 2 cores")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
        ax = a.twinx()
        ax.plot(n, [p.world_cpu_us + p.agents_cpu_us for p in lockstep], "x-", color="C3",
                alpha=0.6)
        ax.set_ylabel("CPU us per robot-step, world + agents (x)", color="C3")
        ax.set_ylim(bottom=0)
    if batch:
        w = [p.arenas for p in batch]
        b.plot(w, [p.robot_steps_per_s for p in batch], "o-",
               label=f"robot-steps/s ({batch[0].robots} robots per arena)")
        b.set_xscale("log", base=4)
        b.set_yscale("log")
        b.set_xticks(w, [f"{k:,}" for k in w], fontsize=7)
        b.set_xlabel("arenas")
        b.set_ylabel("robot-steps/s")
        b.set_title("batch engine, one process")
        b.grid(True, which="both", alpha=0.3)
        bx = b.twinx()
        bx.plot(w, [max(p.peak_bytes, p.state_bytes) / 2**20 for p in batch], "x-",
                color="C3", alpha=0.6)
        bx.set_yscale("log")
        bx.set_ylabel("memory of the engine, MiB (x)", color="C3")
        b.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench scaling")
    p.add_argument("--robots", type=int, nargs="*", default=ROBOTS,
                   help="robot counts of the lockstep world (default 1 2 4 8 16 32; none: skip)")
    p.add_argument("--robot-steps", type=int, default=6000,
                   help="robot-steps per lockstep measurement (default 6000)")
    p.add_argument("--min-steps", type=int, default=200,
                   help="at least this many lockstep steps (default 200)")
    p.add_argument("--no-pingpong", action="store_true",
                   help="leave out the bare ping-pong beside each robot count")
    p.add_argument("--arenas", type=int, nargs="*", default=ARENAS,
                   help="arena counts of the batch engine (default 1 4 ... 65536; none: skip)")
    p.add_argument("--arena-robots", type=int, default=4, help="robots per arena (default 4)")
    p.add_argument("--budget", type=float, default=2e6,
                   help="robot-steps per batch measurement (default 2e6)")
    p.add_argument("--plot", type=Path, help="write the figure (PNG) here")
    p.add_argument("--json", type=Path, help="write every figure as JSON here")
    p.add_argument("--batch-one", type=int, nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.batch_one:
        print(json.dumps(asdict(_one_batch(*args.batch_one))), flush=True)
        return 0
    for n in [*args.robots, *args.arenas]:
        if n < 1:
            p.error(f"robot and arena counts must be positive, got {n}")
    started = time.monotonic()
    lockstep: list[LockstepPoint] = []
    if args.robots:
        print(f"{'robots':>6} {'arena m':>7} {'steps':>6} {'steps/s':>8} {'x real':>6} "
              f"{'robot-steps/s':>14} "
              f"{'CPU us/robot-step: world':>25} {'agents':>7} {'cores':>6} "
              f"{'ping-pong robot-steps/s':>24}", flush=True)
    for n in args.robots:
        steps = max(args.min_steps, args.robot_steps // n)
        pt = measure_robots(n, steps, not args.no_pingpong)
        lockstep.append(pt)
        bare = f"{pt.pingpong_steps_per_s * n:>24,.0f}" if pt.pingpong_steps_per_s else \
            f"{'-':>24}"
        print(f"{n:>6} {arena_size(n):>7.2f} {steps:>6} {pt.steps_per_s:>8,.0f} "
              f"{pt.steps_per_s * CONTROL_PERIOD:>6.1f} {pt.robot_steps_per_s:>14,.0f} "
              f"{pt.world_cpu_us:>25,.0f} {pt.agents_cpu_us:>7,.0f} {pt.cores:>6.2f} {bare}",
              flush=True)
    batch: list[BatchPoint] = []
    if args.arenas:
        print(f"\n{'arenas':>6} {'robots':>6} {'steps':>5} {'robot-steps/s':>14} "
              f"{'(per CPU s)':>12} {'state MiB':>10} {'peak MiB':>9} {'state B/robot':>13}",
              flush=True)
    for w in args.arenas:
        bp = measure_arenas(w, args.arena_robots, args.budget)
        batch.append(bp)
        per = bp.state_bytes / (w * bp.robots)
        print(f"{w:>6} {bp.robots:>6} {bp.steps:>5} {bp.robot_steps_per_s:>14,.0f} "
              f"{bp.robot_steps_per_cpu_s:>12,.0f} {_mib(bp.state_bytes):>10} "
              f"{_mib(bp.peak_bytes):>9} {per:>13,.0f}", flush=True)
    print(f"\n({time.monotonic() - started:.0f} s)")
    if args.plot:
        plot(lockstep, batch, args.plot)
        print(f"figure: {args.plot}")
    if args.json:
        args.json.write_text(json.dumps({"lockstep": [asdict(x) for x in lockstep],
                                         "batch": [asdict(x) for x in batch]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
