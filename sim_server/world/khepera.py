"""Facts of the Khepera III robot (from Webots' Khepera3.proto, which the paper used)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["KHEPERA", "Khepera"]


@dataclass(frozen=True)
class Khepera:
    body_radius: float = 0.064  # m (the paper: 12 cm diameter)
    body_height: float = 0.062  # m
    mass: float = 0.69  # kg
    wheel_radius: float = 0.0212  # m
    wheel_separation: float = 0.0916  # m
    max_wheel_velocity: float = 19.1  # rad/s
    max_wheel_torque: float = 0.057  # N m per wheel motor
    wheel_mass: float = 0.01  # kg each
    sensor_height: float = 0.027  # m above the floor
    # IR sensors ds0..ds8, angle counter-clockwise from forward, beams pointing radially out.
    sensor_angles_deg: tuple[float, ...] = (
        129.2, 76.8, 42.9, 13.3, -13.3, -42.9, -76.8, -129.2, 180.0,
    )
    # Rays start at the body surface, so a touching obstacle reads distance 0.
    sensor_radius: float = 0.064  # m from the centre

    @property
    def max_speed(self) -> float:
        """Rim speed of a wheel at full command, m/s (about 0.405)."""
        return self.max_wheel_velocity * self.wheel_radius

    @property
    def motor_acceleration(self) -> float:
        """The acceleration (m/s^2) the two motors' torque limit allows the robot, about 7.6:
        2 (max_wheel_torque / wheel_radius) / (mass + 2 wheel_mass). Webots' velocity-
        controlled motors apply at most that torque, so a speed change takes time there
        (rotational inertia and rolling friction ignored; the wheels' grip, mu g ~ 9.8 m/s^2
        with Webots' default friction 1, is not the binding limit)."""
        force = 2.0 * self.max_wheel_torque / self.wheel_radius
        return force / (self.mass + 2.0 * self.wheel_mass)

    @property
    def sensor_angles(self) -> np.ndarray:
        """Sensor directions in radians, shape (9,)."""
        return np.deg2rad(np.asarray(self.sensor_angles_deg, dtype=np.float64))

    @property
    def sensors(self) -> int:
        return len(self.sensor_angles_deg)


KHEPERA = Khepera()
