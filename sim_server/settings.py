"""Settings of the world server around the world model (the model's own are `WorldConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from swarm_common.config import ConfigError, check_ranges, setting

__all__ = ["NODE_NAME", "ServerConfig"]

NODE_NAME = "world_server"


@dataclass(frozen=True)
class ServerConfig:
    """How the world server steps and what it publishes."""

    seed: int = setting(
        0, "run seed: start poses, sensor noise and wheel slip follow from it", low=0,
        high=2**63 - 1)
    clock: Literal["lockstep", "realtime"] = setting(
        "lockstep",
        "lockstep: step k waits for every robot's command for k; realtime: step at wall rate")
    command_timeout: float = setting(
        2.0, "Lockstep: wall seconds to wait for a robot's command before it counts as a miss.",
        low=0.0, high=3600.0, low_open=True)
    startup_timeout: float = setting(
        120.0,
        "Lockstep: wall seconds to wait for every agent to connect and answer step 0 (at least 1: "
        "DDS discovery of agents that are already running takes up to about a second).",
        low=1.0, high=86400.0)
    recorder_timeout: float = setting(
        10.0,
        "Lockstep: the world waits while the recorder (/recorder/progress) is more than 50 steps "
        "behind; after this many wall seconds without progress it steps on without it until it "
        "catches up (0: never wait; a recorder that far behind loses the oldest messages).",
        low=0.0, high=3600.0)
    command_expiry: float = setting(
        0.5, "Realtime: a robot with no command for this long (wall seconds) stops.", low=0.0,
        high=60.0, low_open=True)
    poses_every: int = setting(
        1, "Publish /world/poses every this many steps, while some reader subscribes (0: never).",
        low=0, high=10**9)
    snapshot_rate: float = setting(
        20.0,
        "Publish /world/snapshot (poses and scans of one step, for viewers) at most this many "
        "times a wall second, while some reader subscribes (0: never).",
        low=0.0, high=1000.0)
    step_rate: float = setting(
        0.0,
        "Lockstep: step at most this many times a wall second (0: as fast as the agents "
        "answer). The numbers do not change; e.g. 31.25 shows a run in real time.",
        low=0.0, high=1e6)
    max_steps: int = setting(
        0, "Stop after this many steps (0: run until stopped).", low=0, high=2**62)
    extra_subscribers: int = setting(
        0,
        "Lockstep: also wait for this many more readers of every scan topic (e.g. 1 for the "
        "recorder) before stepping, so that they see the run from step 0.",
        low=0, high=100)
    await_recorder: bool = setting(
        False,
        "Lockstep: also wait, before stepping, for a recorder to say it records (on "
        "/recorder/progress, once it sees every agent's publishers), so that the bag holds "
        "every Evaluation from the first. ./swarm run sets it when it records.")
    initial_poses: tuple[float, ...] = setting(
        (),
        "Start poses x0, y0, heading0, x1, ... (m, rad; empty: random). Evaluation ids still "
        "re-pose robots unless the world's randomise_poses is false.")
    on_robot_lost: Literal["park", "remove", "stop"] = setting(
        "park",
        "A robot whose agent is gone (its liveliness on /robot_<i>/alive lapsed, or it left): "
        "park: it stands still where it is, an obstacle; remove: it leaves the arena until its "
        "agent returns; stop: the world ends the run (exit code 4) when an agent is lost.")
    exit_when_done: bool = setting(
        False, "Exit (code 0) once every robot's agent has come and left (done); an agent whose "
        "liveliness lapsed may come back and is waited for (see lost_timeout).")
    lost_after_misses: int = setting(
        5,
        "Lockstep: a robot whose live agent sent no valid command for this many steps in a row is "
        "lost as if its agent were gone (on_robot_lost applies; 0: never).",
        low=0, high=10**9)
    lost_timeout: float = setting(
        30.0,
        "Wall seconds a robot may stay lost before the run gives up on it: `./swarm run` ends (or "
        "restarts the agent, with --max-restarts), and a world whose every robot is lost that "
        "long exits (code 4) (0: wait for them forever).",
        low=0.0, high=86400.0)
    watchdog_timeout: float = setting(
        60.0,
        "Wall seconds start-up (to serving) and shutdown may take: past it the process writes "
        "every thread's stack to its log and exits (code 1), even if stuck inside DDS (0: never).",
        low=0.0, high=86400.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        if len(self.initial_poses) % 3:
            raise ConfigError(f"{name}.initial_poses has {len(self.initial_poses)} values: "
                              f"expected x, y, heading for each robot", setting="initial_poses",
                              problem=f"{len(self.initial_poses)} values: expected x, y, "
                                      f"heading for each robot")
        bad = [(i, v) for i, v in enumerate(self.initial_poses) if not math.isfinite(v)]
        if bad:
            at, value = bad[0]
            what = f"[{at}] = {value} (robot {at // 3}'s {('x', 'y', 'heading')[at % 3]})"
            raise ConfigError(f"{name}.initial_poses{what}: expected a finite number",
                              setting="initial_poses",
                              problem=f"initial_poses{what}: expected a finite number")
