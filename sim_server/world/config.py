"""Configuration of the world model, shared by the PyBullet and the batch backends."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_server.world.khepera import KHEPERA
from swarm_common.config import check_ranges, invalid, setting

__all__ = ["WorldConfig"]


@dataclass(frozen=True)
class WorldConfig:
    """The arena and its sources of uncertainty. Defaults are the paper's set-up."""

    robots: int = setting(4, "robots in the arena", low=1, high=64)
    arena_size: float = setting(
        1.0, "m, square side; the arena is centred on the origin", low=0.3, high=10.0)
    control_period: float = setting(
        0.032, "s (a 20 s evaluation = 625 steps)", low=0.0, high=1.0, low_open=True)
    physics_substeps: int = setting(4, "physics steps per control period", low=1, high=100)
    sensor_noise: bool = setting(True, "the IR lookup table's noise")
    wheel_slip: float = setting(
        0.1, "relative slip: realised speed = command * U(1 - s, 1 + s)", low=0.0, high=1.0,
        high_open=True)
    wheel_acceleration: float = setting(
        0.0,
        "Limit (m/s^2 at the wheel rim) on how fast a wheel's realised speed follows its command; "
        "0: none, a command is realised within its control step (the kinematic model). Webots' "
        "torque-limited Khepera III motors allow ~7.6 (`KHEPERA.motor_acceleration`).",
        low=0.0, high=1000.0)
    actuation_delay: int = setting(
        0,
        "Control steps between a command's arrival and its effect (0: the step it arrives in). A "
        "delayed robot drives its commands of `actuation_delay` steps earlier; placed robots "
        "start at rest with nothing pending.",
        low=0, high=10)
    contact_friction: float = setting(
        0.0,
        "Coulomb friction coefficient of the robots' contacts with walls and with each other; 0: "
        "frictionless, a robot pushing an obstacle slides along it. Webots' default contact "
        "(ContactProperties coulombFriction) is 1: a robot pushing a wall within 45 degrees of "
        "its normal stays stuck.",
        low=0.0, high=10.0)
    randomise_poses: bool = setting(True, "a new evaluation / episode id randomises the pose")
    pose_clearance: float = setting(
        0.01, "m kept free around a random pose (walls and robots)", low=0.0, high=0.1)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        delay = self.actuation_delay
        if isinstance(delay, bool) or not float(delay).is_integer():
            raise invalid(name, "actuation_delay", self.actuation_delay,
                          "expected a whole number of control steps")
        radius = KHEPERA.body_radius
        free = (self.arena_size - 2 * (radius + self.pose_clearance)) ** 2
        if self.robots * (2 * radius + self.pose_clearance) ** 2 > 0.5 * free:
            raise invalid(name, "robots", self.robots,
                          f"too many robots for a {self.arena_size} m arena; use fewer robots "
                          f"or a larger arena_size")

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
