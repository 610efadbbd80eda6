"""Configuration of the world model, shared by the PyBullet and the batch backends."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_server.world.khepera import KHEPERA
from swarm_common.config import ConfigError, check_range

__all__ = ["WorldConfig"]


@dataclass(frozen=True)
class WorldConfig:
    """The arena and its sources of uncertainty. Defaults are the paper's set-up."""

    robots: int = 4  # robots in the arena
    arena_size: float = 1.0  # m, square side; the arena is centred on the origin
    control_period: float = 0.032  # s (a 20 s evaluation = 625 steps)
    physics_substeps: int = 4  # physics steps per control period
    sensor_noise: bool = True  # the IR lookup table's noise
    wheel_slip: float = 0.1  # relative slip: realised speed = command * U(1 - s, 1 + s)
    # Limit (m/s^2 at the wheel rim) on how fast a wheel's realised speed follows its command;
    # 0: none, a command is realised within its control step (the kinematic model). Webots'
    # torque-limited Khepera III motors allow ~7.6 (`KHEPERA.motor_acceleration`).
    wheel_acceleration: float = 0.0
    # Control steps between a command's arrival and its effect (0: the step it arrives in). A
    # delayed robot drives its commands of `actuation_delay` steps earlier; placed robots start
    # at rest with nothing pending.
    actuation_delay: int = 0
    # Coulomb friction coefficient of the robots' contacts with walls and with each other;
    # 0: frictionless, a robot pushing an obstacle slides along it. Webots' default contact
    # (ContactProperties coulombFriction) is 1: a robot pushing a wall within 45 degrees of
    # its normal stays stuck.
    contact_friction: float = 0.0
    randomise_poses: bool = True  # a new evaluation / episode id randomises the pose
    pose_clearance: float = 0.01  # m kept free around a random pose (walls and robots)

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_range(name, "robots", self.robots, 1, 64)  # as the agent
        check_range(name, "arena_size", self.arena_size, 0.3, 10.0)
        check_range(name, "control_period", self.control_period, 0.0, 1.0, low_open=True)
        check_range(name, "physics_substeps", self.physics_substeps, 1, 100)
        check_range(name, "wheel_slip", self.wheel_slip, 0.0, 1.0, high_open=True)
        check_range(name, "pose_clearance", self.pose_clearance, 0.0, 0.1)
        check_range(name, "wheel_acceleration", self.wheel_acceleration, 0.0, 1000.0)
        delay = self.actuation_delay
        if isinstance(delay, bool) or not float(delay).is_integer():
            raise ConfigError(f"{name}.actuation_delay = {self.actuation_delay!r}: expected a "
                              "whole number of control steps")
        check_range(name, "actuation_delay", self.actuation_delay, 0, 10)
        check_range(name, "contact_friction", self.contact_friction, 0.0, 10.0)
        free = (self.arena_size - 2 * (0.064 + self.pose_clearance)) ** 2
        if self.robots * (2 * 0.064 + self.pose_clearance) ** 2 > 0.5 * free:
            raise ConfigError(
                f"{name}.robots = {self.robots}: too many robots for a "
                f"{self.arena_size} m arena; use fewer robots or a larger arena_size"
            )

    @property
    def half_size(self) -> float:
        return 0.5 * self.arena_size

    @property
    def centre_limit(self) -> float:
        """The largest |x| or |y| of a robot's centre with its body inside the arena (m)."""
        return 0.5 * self.arena_size - KHEPERA.body_radius

    @property
    def speed_change_limit(self) -> float:
        """Largest change of a wheel's realised normalised speed per control step (inf: no
        limit): wheel_acceleration * control_period / the full-command rim speed."""
        if self.wheel_acceleration == 0.0:
            return math.inf
        return self.wheel_acceleration * self.control_period / KHEPERA.max_speed
