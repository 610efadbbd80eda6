"""The live view's pure core: ray geometry, frames, the Foxglove scene (no ROS)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_server.world.khepera import KHEPERA
from sim_server.world.sensor import PROXIMITY_RANGE
from swarmlab.view.scene import (
    EVALUATION_SCHEMA,
    FRAME_SCHEMA,
    EvaluationPoint,
    ViewState,
    ray_segments,
    scene_update,
)


def test_rays_start_on_the_body_and_end_at_the_sensed_obstacle() -> None:
    pose = np.array([0.1, -0.2, 0.3])
    p = np.linspace(0.0, 1.0, 9)
    rays = ray_segments(pose, p)
    assert rays.shape == (9, 4)
    start, end = rays[:, :2], rays[:, 2:]
    assert np.linalg.norm(start - pose[:2], axis=1) == pytest.approx(
        np.full(9, KHEPERA.sensor_radius))
    length = np.linalg.norm(end - start, axis=1)
    assert length == pytest.approx((1.0 - p) * PROXIMITY_RANGE, abs=1e-12)
    # Each ray points along its sensor's direction, turned with the robot.
    direction = np.arctan2(end[:-1, 1] - start[:-1, 1], end[:-1, 0] - start[:-1, 0])
    expected = pose[2] + KHEPERA.sensor_angles[:-1]
    assert np.angle(np.exp(1j * (direction - expected))) == pytest.approx(np.zeros(8), abs=1e-9)


def test_bad_readings_draw_as_nothing_sensed_or_touching() -> None:
    rays = ray_segments(np.zeros(3), np.array([np.nan, -1, 2, 0, 0, 0, 0, 0, 0]))
    length = np.linalg.norm(rays[:, 2:] - rays[:, :2], axis=1)
    assert length[:3] == pytest.approx([PROXIMITY_RANGE, PROXIMITY_RANGE, 0.0])


def _state() -> ViewState:
    s = ViewState(arena_size=1.2, history=3)
    s.on_poses(2.5, np.array([[0.0, 0.0, 0.0], [0.3, 0.2, math.pi / 2]]))
    s.on_scan(1, 77, np.full(9, 0.5))
    for k in range(1, 5):
        s.on_evaluation(EvaluationPoint(0, k, "candidate", k // 2, 0.1 * k, 0.64 * k), "pso")
    return s


def test_a_frame_holds_every_robot_its_rays_and_the_evaluation_under_way() -> None:
    frame = _state().frame()
    json.dumps(frame, allow_nan=False)  # JSON as it is sent
    assert frame["time"] == 2.5 and frame["step"] == 77 and frame["arena_size"] == 1.2
    assert frame["algorithm"] == "pso"
    r0, r1 = frame["robots"]
    assert (r1["x"], r1["y"], r1["theta"]) == (0.3, 0.2, round(math.pi / 2, 4))
    assert r1["proximity"] == [0.5] * 9 and r0["proximity"] == [0.0] * 9
    assert len(r1["rays"]) == 9 and all(set(ray) == {"x0", "y0", "x1", "y1"}
                                        for ray in r1["rays"])
    expected = np.round(ray_segments(np.array([0.3, 0.2, math.pi / 2]), np.full(9, 0.5)), 4)
    assert [[ray[k] for k in ("x0", "y0", "x1", "y1")] for ray in r1["rays"]] == \
        expected.tolist()
    # Robot 0 finished evaluations 1-4: the 5th is under way; robot 1 is on its first (and
    # has no last fitness yet: left out, not null).
    assert (r0["evaluation"], r0["last_fitness"]) == (5, 0.4)
    assert r1["evaluation"] == 1 and "last_fitness" not in r1


def test_the_curve_keeps_a_bounded_history() -> None:
    s = _state()
    assert [e.evaluation for e in s.evaluations] == [2, 3, 4]  # history = 3
    assert s.frame()["mean_fitness"] == pytest.approx(0.3)
    assert ViewState().mean_fitness() is None


def test_the_scene_has_the_arena_and_one_entity_per_robot() -> None:
    # Foxglove's messages are opaque here: look into their protobuf encoding, whose strings
    # are kept as they are.
    frame = _state().frame()
    data = scene_update(frame).encode()
    for text in (b"arena", b"robot_0", b"robot_1", b"robot 0 \xc2\xb7 #5 \xc2\xb7 f 0.40",
                 b"robot 1 \xc2\xb7 #1", b"world"):
        assert text in data, text
    assert b"robot_2" not in data
    two = ViewState()
    two.on_poses(0.0, np.zeros((1, 3)))
    assert len(scene_update(two.frame()).encode()) < len(data)  # one robot fewer


# The part of JSON Schema that Foxglove's and Lichtblick's reader of "jsonschema" channels
# takes (packages/mcap-support/src/parseJsonSchema.ts): anything else makes it throw, and
# the channel cannot be shown.
_READABLE = {"boolean", "string", "number", "integer", "object", "array"}


def _readable(schema: dict, where: str = "") -> None:
    assert schema["type"] == "object", where
    for name, field in schema["properties"].items():
        at = f"{where}.{name}"
        assert isinstance(field.get("type"), str) and field["type"] in _READABLE, at
        if field["type"] == "object":
            _readable(field, at)
        elif field["type"] == "array":
            item = field["items"]
            assert item.get("type") in _READABLE - {"array"}, at
            if item["type"] == "object":
                _readable(item, at + "[]")


def _valid(value: object, schema: dict, where: str = "$") -> None:
    """`value` against the keywords our schemas use (a strict JSON Schema subset)."""
    kind = schema["type"]
    if kind == "object":
        assert isinstance(value, dict), where
        assert set(schema["required"]) <= set(value), (where, set(schema["required"]) - set(value))
        if schema.get("additionalProperties") is False:
            assert set(value) <= set(schema["properties"]), (where, set(value))
        for key, v in value.items():
            _valid(v, schema["properties"][key], f"{where}.{key}")
    elif kind == "array":
        assert isinstance(value, list), where
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value))
        for k, v in enumerate(value):
            _valid(v, schema["items"], f"{where}[{k}]")
    elif kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), where
    elif kind == "number":
        assert isinstance(value, (int, float)) and not isinstance(value, bool), where
        assert schema.get("minimum", -math.inf) <= value <= schema.get("maximum", math.inf)
    elif kind == "string":
        assert isinstance(value, str), where
    else:
        raise AssertionError(f"{where}: type {kind}")


def test_the_json_channels_schemas_describe_what_is_sent_and_foxglove_reads_them() -> None:
    for schema in (FRAME_SCHEMA, EVALUATION_SCHEMA):
        _readable(schema)
        assert json.loads(json.dumps(schema)) == schema and schema["title"].startswith("swarmlab.")
    early = ViewState()  # nothing yet: no robots, no fitness
    frames = [early.frame(), _state().frame()]
    early.on_poses(0.1, np.zeros((3, 3)))
    frames.append(early.frame())
    for frame in frames:
        _valid(json.loads(json.dumps(frame)), FRAME_SCHEMA)
    assert "mean_fitness" not in frames[0] and "mean_fitness" in frames[1]
    for point in _state().evaluations:
        _valid(json.loads(json.dumps(point.as_dict())), EVALUATION_SCHEMA)
    # and the check can fail: a field the schema does not know, or one of the wrong type
    with pytest.raises(AssertionError):
        _valid({**frames[1], "extra": 1}, FRAME_SCHEMA)
    with pytest.raises(AssertionError):
        _valid({**_state().evaluations[0].as_dict(), "fitness": None}, EVALUATION_SCHEMA)
