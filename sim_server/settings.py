"""Settings of the world server around the world model (the model's own are `WorldConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from swarm_common.config import ConfigError, check_range

__all__ = ["NODE_NAME", "ServerConfig"]

NODE_NAME = "world_server"


@dataclass(frozen=True)
class ServerConfig:
    """How the world server steps and what it publishes."""

    seed: int = 0  # run seed: start poses, sensor noise and wheel slip follow from it
    # lockstep: step k waits for every robot's command for k; realtime: step at wall rate
    clock: Literal["lockstep", "realtime"] = "lockstep"
    # Lockstep: wall seconds to wait for a robot's command before it counts as a miss.
    command_timeout: float = 2.0
    # Lockstep: wall seconds to wait for every agent to connect and answer step 0.
    startup_timeout: float = 120.0
    # Lockstep: the world waits while the recorder (/recorder/progress) is more than 50 steps
    # behind; after this many wall seconds without progress it steps on without it until it
    # catches up (0: never wait; a recorder that far behind loses the oldest messages).
    recorder_timeout: float = 10.0
    # Realtime: a robot with no command for this long (wall seconds) stops.
    command_expiry: float = 0.5
    # Publish /world/poses every this many steps, while some reader subscribes (0: never).
    poses_every: int = 1
    # Publish /world/snapshot (poses and scans of one step, for viewers) at most this many
    # times a wall second, while some reader subscribes (0: never).
    snapshot_rate: float = 20.0
    # Stop after this many steps (0: run until stopped).
    max_steps: int = 0
    # Lockstep: also wait for this many more readers of every scan topic (e.g. 1 for the
    # recorder) before stepping, so that they see the run from step 0.
    extra_subscribers: int = 0
    # Start poses x0, y0, heading0, x1, ... (m, rad; empty: random). Evaluation ids still
    # re-pose robots unless the world's randomise_poses is false.
    initial_poses: tuple[float, ...] = ()
    # A robot whose agent is gone (its command publisher's liveliness lapsed, or it left):
    # park: it stands still where it is, an obstacle; remove: it leaves the arena until its
    # agent returns; stop: the world ends the run (exit code 4) when an agent is lost.
    on_robot_lost: Literal["park", "remove", "stop"] = "park"
    # Exit (code 0) once every robot's agent has come and gone (done or lost).
    exit_when_done: bool = False

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_range(name, "seed", self.seed, 0, 2**63 - 1)
        check_range(name, "command_timeout", self.command_timeout, 0.0, 3600.0, low_open=True)
        check_range(name, "startup_timeout", self.startup_timeout, 0.0, 86400.0, low_open=True)
        check_range(name, "recorder_timeout", self.recorder_timeout, 0.0, 3600.0)
        check_range(name, "command_expiry", self.command_expiry, 0.0, 60.0, low_open=True)
        check_range(name, "poses_every", self.poses_every, 0, 10**9)
        check_range(name, "snapshot_rate", self.snapshot_rate, 0.0, 1000.0)
        check_range(name, "max_steps", self.max_steps, 0, 2**62)
        check_range(name, "extra_subscribers", self.extra_subscribers, 0, 100)
        if len(self.initial_poses) % 3:
            raise ConfigError(f"{name}.initial_poses has {len(self.initial_poses)} values: "
                              f"expected x, y, heading for each robot")
        bad = [(i, v) for i, v in enumerate(self.initial_poses) if not math.isfinite(v)]
        if bad:
            at, value = bad[0]
            raise ConfigError(f"{name}.initial_poses[{at}] = {value} (robot {at // 3}'s "
                              f"{('x', 'y', 'heading')[at % 3]}): expected a finite number")
