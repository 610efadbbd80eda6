"""The ROS backend's holdings (`swarmlab.envs.ros`): how it gets its world (`RosOptions`),
the world processes it started, what it holds outside Python and releases (`Resources`),
its rclpy context, and the warning for scans its robots refused."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rclpy.context import Context
from rclpy.node import Node

from swarm_common.config import ConfigError, check_range, from_mapping
from swarm_ros.waiter import Waiter
from swarmlab.procs import DomainLease, ProcessGroup, Spawned

__all__ = ["RefusalWarning", "Resources", "RosOptions", "StartedWorld", "WorldServerError",
           "init_context", "last_line", "ros_options", "yaml_value"]

_STOP_GRACE = 5.0  # s: SIGINT, then SIGTERM (2 s), then SIGKILL (procs.ProcessGroup.stop)


class WorldServerError(RuntimeError):
    """The world server is gone, or did not answer in time (a one-line message)."""


@dataclass(frozen=True)
class RosOptions:
    """How the ROS backend gets its world and how long it waits for it."""

    # None: lease a free ROS domain and start a world on it; N: attach to the lockstep world
    # already serving ROS domain N (its seed and settings decide).
    domain: int | None = None
    # "localhost" or "subnet" (ROS_AUTOMATIC_DISCOVERY_RANGE of this process's participant
    # and of a started world); None: localhost for a started world, the caller's
    # environment when attaching.
    discovery: str | None = None
    # Wall seconds to wait for the world's scans after a command (a step or a reset).
    timeout: float = 30.0
    # Wall seconds to wait for a world to start (or, attached, to answer) and publish scans.
    startup_timeout: float = 60.0
    # Keep the started worlds' logs here (world.<k>.log); None: a temporary folder, removed
    # at close.
    log_dir: str | None = None

    def __post_init__(self) -> None:
        name = type(self).__name__
        if self.domain is not None:
            check_range(name, "domain", self.domain, 0, 232)
        if self.discovery not in (None, "localhost", "subnet"):
            raise ConfigError(f"{name}.discovery = {self.discovery!r}: expected 'localhost', "
                              "'subnet' or None")
        check_range(name, "timeout", self.timeout, 0.0, 86400.0, low_open=True)
        check_range(name, "startup_timeout", self.startup_timeout, 0.0, 86400.0, low_open=True)


def ros_options(value: RosOptions | Mapping[str, Any] | None) -> RosOptions:
    """`RosOptions` of an environment's ``ros=`` argument (None: the defaults)."""
    if value is None:
        return RosOptions()
    if isinstance(value, RosOptions):
        return value
    if isinstance(value, Mapping):
        return from_mapping(RosOptions, value)
    raise ConfigError(f"ros = {value!r}: expected a RosOptions or a mapping of its settings "
                      f"({', '.join(f.name for f in fields(RosOptions))})")


def yaml_value(value: Any) -> str:
    """`value` as the YAML that `--set KEY=VALUE` parses back to it exactly (floats by repr)."""
    return yaml.safe_dump(value, default_flow_style=True).removesuffix("\n...\n").strip()


def last_line(path: Path | None) -> str:
    """The last non-empty line of a log (its last 4 kB), on one line, at most 300 chars."""
    if path is None:
        return ""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            tail = f.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [" ".join(line.split()) for line in tail.splitlines() if line.strip()]
    return lines[-1][:300] if lines else ""


@dataclass
class StartedWorld:
    """One started world process and the start-up settings it was given."""

    member: Spawned
    seed: int
    poses: tuple[float, ...] | None  # its initial_poses (randomise_poses off), or None
    randomise: bool  # its randomise_poses: a new evaluation id re-poses a robot
    fresh: bool = True  # not yet sent a command: still at its step 0


class Resources:
    """What a `RosArena` holds outside Python: released by `close()`, or when the arena is
    collected (or the interpreter exits) without it."""

    def __init__(self) -> None:
        self.context: Context | None = None
        self.node: Node | None = None
        self.waiter: Waiter | None = None
        self.group: ProcessGroup | None = None
        self.lease: DomainLease | None = None
        self.temp_dir: str | None = None

    def stop_worlds(self) -> None:
        if self.group is not None:
            self.group.stop(grace=_STOP_GRACE)

    def close(self) -> None:
        self.stop_worlds()  # first: the lease must outlive every world on its domain
        if self.waiter is not None:
            with contextlib.suppress(Exception):
                self.waiter.close()
            self.waiter = None
        if self.node is not None:
            with contextlib.suppress(Exception):
                self.node.destroy_node()
            self.node = None
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
            self.context = None
        if self.lease is not None:
            self.lease.release()
            self.lease = None
        if self.temp_dir is not None:
            shutil.rmtree(self.temp_dir, ignore_errors=True)
            self.temp_dir = None


class RefusalWarning:
    """Robot `robot`'s refused scans (not the world's: never taken), counted, and told as a
    RuntimeWarning at most once every `PERIOD` s with the count so far (a stray publisher
    at the control rate would otherwise warn 60 times a second: each text names its step,
    so Python's once-per-text filter does not hold it back)."""

    PERIOD = 2.0

    def __init__(self, robot: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.robot = robot
        self.count = 0
        self._clock = clock
        self._last = -float("inf")

    def __call__(self, what: str) -> None:
        self.count += 1
        now = self._clock()
        if now - self._last < self.PERIOD:
            return
        self._last = now
        warnings.warn(f"robot {self.robot}: refused {what} ({self.count} so far; a publisher "
                      f"other than the world?)", RuntimeWarning, stacklevel=2)


def init_context(domain: int, discovery: str | None) -> Context:
    """A fresh rclpy context on `domain` without signal handlers (Ctrl-C stays the
    caller's); with `discovery`, ROS_AUTOMATIC_DISCOVERY_RANGE is set while rcl reads it."""
    context = Context()
    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE",
                                            "ROS_LOCALHOST_ONLY")}
    try:
        if discovery is not None:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
            os.environ.pop("ROS_LOCALHOST_ONLY", None)
        rclpy.init(context=context, domain_id=domain)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return context
