"""What the live view shows, built from the world's and the agents' messages (no ROS here).

`ViewState` keeps the latest of everything (poses, scans, the evaluation under way per
robot, the finished evaluations) and turns it into a frame: a JSON-able dict with every
robot's pose, heading and nine IR rays (from the sensor surface along the beam, as far as
the reading says an obstacle is, coloured by proximity), for our page and for Foxglove's Raw
Messages and Plot panels. `scene_update` turns the same frame into a Foxglove `SceneUpdate`
for its 3D panel. The ray geometry is the world's own (`sim_server.world.sensor.ray_segments`,
shared with `bag replay`), so what is drawn is what the robot senses.

`FRAME_SCHEMA` and `EVALUATION_SCHEMA` are the JSON schemas of a frame and of
`EvaluationPoint.as_dict()`, which the view advertises with its JSON channels. They keep to
what Foxglove's and Lichtblick's JSON-schema reader takes (it throws on anything else and
the channel is then unusable): one type name per field, arrays of numbers, strings or
objects but not of arrays. That is why a ray is an object {x0, y0, x1, y1} and why a value
not known yet (a fitness before the first evaluation) is left out rather than null.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_server.world.khepera import KHEPERA
from sim_server.world.sensor import ray_segments

__all__ = ["EVALUATION_SCHEMA", "FRAME_SCHEMA", "EvaluationPoint", "ViewState",
           "ray_segments", "scene_update"]

_ANGLES = KHEPERA.sensor_angles
_SENSORS = len(_ANGLES)


def _number(description: str, **bounds: float) -> dict[str, Any]:
    return {"type": "number", "description": description, **bounds}


def _integer(description: str) -> dict[str, Any]:
    return {"type": "integer", "description": description}


def _object(title: str, description: str, properties: dict[str, Any],
            optional: tuple[str, ...] = ()) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": properties,
            "required": [k for k in properties if k not in optional],
            "additionalProperties": False}


EVALUATION_SCHEMA: dict[str, Any] = _object(
    "swarmlab.EvaluationPoint", "One finished evaluation (PSO) or episode (Q-learning)", {
        "robot": _integer("robot index, 0-based"),
        "evaluation": _integer("the agent's evaluation / episode id (1, 2, ...)"),
        "kind": {"type": "string", "description": "what was evaluated, as the agent says: "
                 "candidate, reevaluation, final (PSO) or episode (Q-learning)"},
        "iteration": _integer("PSO iteration (0-based); for Q-learning the episode index"),
        "fitness": _number("fitness of the evaluation; for Q-learning the mean reward"),
        "end": _number("simulated time at the end of the evaluation, s"),
    })

_RAY = _object("swarmlab.ViewFrame.Ray", "An IR ray: from the sensor along its beam to "
               "what it senses (m, world frame)", {
                   "x0": _number("start x, m"), "y0": _number("start y, m"),
                   "x1": _number("end x, m"), "y1": _number("end y, m")})

_ROBOT = _object("swarmlab.ViewFrame.Robot", "One robot", {
    "robot": _integer("robot index, 0-based"),
    "x": _number("x, m"), "y": _number("y, m"),
    "theta": _number("heading, rad (counter-clockwise from +x)"),
    "proximity": {"type": "array", "minItems": _SENSORS, "maxItems": _SENSORS,
                  "items": _number("0 (nothing sensed) to 1 (touching)", minimum=0.0,
                                   maximum=1.0),
                  "description": "the IR sensors' normalised readings"},
    "rays": {"type": "array", "minItems": _SENSORS, "maxItems": _SENSORS, "items": _RAY,
             "description": "one ray per IR sensor"},
    "evaluation": _integer("the evaluation / episode under way"),
    "last_fitness": _number("fitness of the robot's last finished evaluation (left out "
                            "before its first)"),
}, optional=("last_fitness",))

FRAME_SCHEMA: dict[str, Any] = _object(
    "swarmlab.ViewFrame", "The live view's frame: every robot's pose, IR rays and "
    "evaluation", {
        "time": _number("simulated time of the poses, s"),
        "step": _integer("the world's step of the latest scan (-1 before the first)"),
        "arena_size": _number("side of the square arena, m"),
        "algorithm": {"type": "string", "description": "the agents' algorithm (pso, "
                      "qlearn-table, qlearn-nn; empty before the first evaluation)"},
        "evaluations": _integer("finished evaluations / episodes kept for the curve"),
        "mean_fitness": _number("mean fitness of the last 20 evaluations (left out before "
                                "the first)"),
        "radius": _number("a robot's body radius, m"),
        "robots": {"type": "array", "items": _ROBOT, "description": "every robot"},
    }, optional=("mean_fitness",))


@dataclass(frozen=True)
class EvaluationPoint:
    """One finished evaluation (PSO) or episode (Q-learning), for the learning curve."""

    robot: int
    evaluation: int
    kind: str
    iteration: int
    fitness: float
    end: float  # s of simulated time

    def as_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "evaluation": self.evaluation, "kind": self.kind,
                "iteration": self.iteration, "fitness": self.fitness, "end": self.end}


@dataclass
class ViewState:
    """The latest state of a running world, as the viewer has heard it."""

    arena_size: float = 1.0
    history: int = 20_000  # finished evaluations kept for the curve
    time: float = 0.0  # s of simulated time of the latest poses
    step: int = -1
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    proximity: dict[int, np.ndarray] = field(default_factory=dict)
    last: dict[int, EvaluationPoint] = field(default_factory=dict)
    evaluations: deque[EvaluationPoint] = field(default_factory=deque)
    algorithm: str = ""

    @property
    def robots(self) -> int:
        return int(self.poses.shape[0])

    def on_poses(self, time: float, poses: np.ndarray) -> None:
        """Poses (robots, 3): x, y, heading."""
        self.time, self.poses = float(time), np.asarray(poses, dtype=np.float64)

    def on_scan(self, robot: int, step: int, proximity: np.ndarray) -> None:
        self.proximity[robot] = np.asarray(proximity, dtype=np.float64)
        self.step = max(self.step, int(step))

    def under_way(self, robot: int) -> int:
        """The evaluation / episode id under way: an agent numbers its evaluations 1, 2, ...
        in the order it runs them, so the one after the last finished."""
        last = self.last.get(robot)
        return 1 if last is None else last.evaluation + 1

    def on_evaluation(self, point: EvaluationPoint, algorithm: str = "") -> None:
        self.last[point.robot] = point
        self.evaluations.append(point)
        while len(self.evaluations) > self.history:
            self.evaluations.popleft()
        if algorithm:
            self.algorithm = algorithm

    def mean_fitness(self, last: int = 20) -> float | None:
        """The mean fitness of the last `last` evaluations (None before the first)."""
        if not self.evaluations:
            return None
        k = min(last, len(self.evaluations))  # from the deque's right end: O(k)
        return float(sum(self.evaluations[-j].fitness for j in range(1, k + 1)) / k)

    def frame(self) -> dict[str, Any]:
        """Everything the page draws, as JSON-able values (rounded to 0.1 mm), built with
        whole-array operations (the viewer makes 20 a second on the run's cores)."""
        n = self.robots
        poses = self.poses[:n]
        prox = np.zeros((n, len(_ANGLES)))
        for i, p in self.proximity.items():
            if i < n:
                prox[i] = p
        rays = ray_segments(poses, prox)
        xyt = np.round(poses, 4).tolist()
        rays_out = np.round(rays, 4).tolist()
        prox_out = np.round(np.clip(np.nan_to_num(prox, nan=0.0), 0.0, 1.0), 3).tolist()
        robots = []
        for i in range(n):
            robot: dict[str, Any] = {
                "robot": i, "x": xyt[i][0], "y": xyt[i][1], "theta": xyt[i][2],
                "proximity": prox_out[i],
                "rays": [{"x0": x0, "y0": y0, "x1": x1, "y1": y1}
                         for x0, y0, x1, y1 in rays_out[i]],
                "evaluation": self.under_way(i),
            }
            last = self.last.get(i)
            if last is not None:
                robot["last_fitness"] = round(last.fitness, 4)
            robots.append(robot)
        frame: dict[str, Any] = {
            "time": round(self.time, 3), "step": self.step, "arena_size": self.arena_size,
            "algorithm": self.algorithm, "evaluations": len(self.evaluations),
            "radius": KHEPERA.body_radius, "robots": robots}
        mean = self.mean_fitness()
        if mean is not None:
            frame["mean_fitness"] = round(mean, 4)
        return frame


def _color(p: float) -> Any:
    from foxglove.messages import Color

    p = min(max(p, 0.0), 1.0)  # green (nothing sensed) to red (touching)
    return Color(r=p, g=1.0 - 0.6 * p, b=0.2 * (1.0 - p), a=1.0)


def scene_update(frame: dict[str, Any]) -> Any:
    """The frame as a Foxglove SceneUpdate in frame "world": the arena's walls, each robot
    (a cylinder with a heading arrow and a label) and its nine rays coloured by proximity."""
    from foxglove.messages import (
        ArrowPrimitive,
        Color,
        CylinderPrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        TextPrimitive,
        Timestamp,
        Vector3,
    )

    sec = int(frame["time"])
    stamp = Timestamp(sec, round((frame["time"] - sec) * 1e9))
    half = 0.5 * frame["arena_size"]
    corners = [Point3(x=sx * half, y=sy * half, z=0.0)
               for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    walls = SceneEntity(timestamp=stamp, frame_id="world", id="arena", lines=[LinePrimitive(
        type=LinePrimitiveLineType.LineLoop, thickness=0.01, points=corners,
        color=Color(r=0.8, g=0.8, b=0.8, a=1.0))])
    entities = [walls]
    radius = frame["radius"]
    for r in frame["robots"]:
        heading = Quaternion(x=0.0, y=0.0, z=math.sin(r["theta"] / 2), w=math.cos(r["theta"] / 2))
        pose = Pose(position=Vector3(x=r["x"], y=r["y"], z=0.031), orientation=heading)
        points, colors = [], []
        for ray, p in zip(r["rays"], r["proximity"], strict=True):
            points += [Point3(x=ray["x0"], y=ray["y0"], z=0.027),
                       Point3(x=ray["x1"], y=ray["y1"], z=0.027)]
            colors += [_color(p), _color(p)]
        label = f"robot {r['robot']}"
        if r["evaluation"] is not None:
            label += f" · #{r['evaluation']}"
        if r.get("last_fitness") is not None:
            label += f" · f {r['last_fitness']:.2f}"
        entities.append(SceneEntity(
            timestamp=stamp, frame_id="world", id=f"robot_{r['robot']}",
            cylinders=[CylinderPrimitive(pose=pose, size=Vector3(x=2 * radius, y=2 * radius,
                                                                 z=0.062),
                                         bottom_scale=1.0, top_scale=1.0,
                                         color=Color(r=0.25, g=0.45, b=0.9, a=0.9))],
            arrows=[ArrowPrimitive(pose=Pose(position=Vector3(x=r["x"], y=r["y"], z=0.07),
                                             orientation=heading),
                                   shaft_length=radius, shaft_diameter=0.01,
                                   head_length=0.03, head_diameter=0.03,
                                   color=Color(r=1.0, g=1.0, b=1.0, a=1.0))],
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=0.004,
                                 points=points, colors=colors)],
            texts=[TextPrimitive(pose=Pose(position=Vector3(x=r["x"], y=r["y"], z=0.12),
                                           orientation=Quaternion(w=1.0)),
                                 billboard=True, font_size=14.0, scale_invariant=True,
                                 color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=label)]))
    return SceneUpdate(entities=entities)
