"""The live view, for real: a world and learning agents over DDS, `./swarm view` serving
them, a Foxglove-protocol client and a headless Chromium (Debian's) watching.

Chromium comes from the system packages (`.ci/run` installs it when missing); without it
the browser test fails, saying so. Set SWARM_VIEW_SHOT=PATH to keep the browser's
screenshot there (docs/view.png is made that way).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from swarmlab.procs import ProcessGroup, Spawned
from tests.ros.runs import alive, pids, wait_for

pytestmark = pytest.mark.ros

ROBOTS = 2
CHROMIUM = "/usr/bin/chromium"


def _swarm(processes: ProcessGroup) -> None:
    """A lockstep world and PSO agents with short evaluations, long enough to outlast a test."""
    processes.spawn("world", ["sim_server", "--robots", str(ROBOTS), "--seed", "3"])
    for i in range(ROBOTS):
        processes.spawn(f"agent_{i}", [
            "robot_agent", "--robot", str(i), "--robots", str(ROBOTS), "--algorithm", "pso",
            "--seed", "3", "--particles", "4", "--iterations", "500",
            "--set", "evaluation_steps=40"])


def _viewer(processes: ProcessGroup) -> tuple[Spawned, str, int]:
    """`./swarm view` on free ports: (member, page URL, WebSocket port)."""
    view = processes.spawn("view", ["swarmlab", "view", "--port", "0", "--http-port", "0"])
    assert view.log_path is not None
    found: list[re.Match[str]] = []

    def announced() -> bool:
        m = re.search(r"live view: (http://\S+)\s+Foxglove: open connection ws://[\d.]+:(\d+)",
                      view.log_path.read_text(errors="replace"))  # type: ignore[union-attr]
        if m:
            found.append(m)
        return bool(found) or view.popen.poll() is not None

    wait_for(announced, 60, "the viewer's address")
    assert found, view.log_path.read_text()
    return view, found[0].group(1), int(found[0].group(2))


@pytest.mark.parametrize("rate", [10.0, 0.0])
def test_the_world_publishes_snapshots_at_most_at_their_rate(processes, probe,
                                                             rate: float) -> None:
    from geometry_msgs.msg import PoseArray
    from swarm_msgs.msg import WorldSnapshot

    from swarm_ros.topics import POSES, QOS, SNAPSHOT

    poses = probe.collect(PoseArray, POSES, QOS)
    snaps = probe.collect(WorldSnapshot, SNAPSHOT, 1)
    processes.spawn("world", ["sim_server", "--robots", "2", "--seed", "3",
                              "--set", f"snapshot_rate={rate}"])
    for i in range(2):
        processes.spawn(f"agent_{i}", ["robot_agent.scripted", "--robot", str(i),
                                       "--left", "0.5", "--right", "0.3"])
    probe.spin_until(lambda: len(poses) > 500, 60, "500 steps")
    t0, n0, k0 = time.monotonic(), len(snaps), len(poses)
    probe.spin_until(lambda: len(poses) > k0 + 2000, 60, "2000 more steps")
    elapsed, got = time.monotonic() - t0, len(snaps) - n0
    if rate == 0:
        assert not snaps
        return
    assert 1 <= got <= rate * elapsed + 2, (got, elapsed)  # not one per step (>= 2000)
    by_step = {round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) / 0.032): m
               for m in poses}
    snap = snaps[-1]
    assert len(snap.poses) == 6 and len(snap.proximity) == 18
    match = by_step[round((snap.header.stamp.sec + snap.header.stamp.nanosec * 1e-9) / 0.032)]
    assert snap.poses[0] == pytest.approx(match.poses[0].position.x, abs=1e-12)
    assert snap.poses[4] == pytest.approx(match.poses[1].position.y, abs=1e-12)


def _channels(ws: Any) -> dict[str, dict]:
    """The channels the server advertises to a new client (after its serverInfo)."""
    info = json.loads(ws.recv(timeout=30))
    assert info["op"] == "serverInfo" and info["name"] == "swarm lab", info
    channels: dict[str, dict] = {}
    deadline = time.monotonic() + 30
    while len(channels) < 3:
        assert time.monotonic() < deadline, f"advertised only {sorted(channels)}"
        msg = ws.recv(timeout=30)
        if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
            channels.update({c["topic"]: c for c in json.loads(msg)["channels"]})
    return channels


@pytest.mark.parametrize("subprotocol", [
    "foxglove.sdk.v1",  # the Foxglove SDK's name: Foxglove
    "foxglove.websocket.v1",  # the published spec's: Lichtblick, older Foxglove Studio
])
def test_foxglove_and_lichtblick_clients_get_the_channels_and_their_schemas(
        processes, subprotocol: str) -> None:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from swarmlab.view.scene import EVALUATION_SCHEMA, FRAME_SCHEMA

    _, _, port = _viewer(processes)  # no world needed: the channels are there from the start
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol], open_timeout=10) as ws:
        assert ws.subprotocol == subprotocol
        assert ws.response.headers["Sec-WebSocket-Protocol"] == subprotocol
        channels = _channels(ws)
    assert channels["/arena"]["schemaName"] == "foxglove.SceneUpdate"
    for topic, schema in (("/swarm/state", FRAME_SCHEMA),
                          ("/swarm/evaluations", EVALUATION_SCHEMA)):
        c = channels[topic]
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema"), c
        assert c["schemaName"] == schema["title"] and c["schema"], c
        assert json.loads(c["schema"]) == schema  # the text itself, as the spec has it
    # and not any name at all: the SDK still decides (HTTP 400, its answer, relayed)
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v2"],
                open_timeout=10)
    assert refused.value.response.status_code == 400


def test_a_protocol_client_gets_the_scene_the_frames_and_the_evaluations(processes) -> None:
    # Under the published spec's name, as Lichtblick asks; the SDK's own name carries the
    # same bytes through the same relay (the page, below, speaks it).
    from websockets.sync.client import connect

    _swarm(processes)
    _, _, port = _viewer(processes)
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                 open_timeout=10) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1"
        channels = _channels(ws)
        assert channels["/arena"]["schemaName"] == "foxglove.SceneUpdate"
        assert channels["/swarm/state"]["encoding"] == "json"
        assert channels["/swarm/evaluations"]["encoding"] == "json"
        subs = {10 + k: topic for k, topic in enumerate(channels)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": channels[topic]["id"]} for sid, topic in subs.items()]}))
        frames: list[dict] = []
        evaluations: list[dict] = []
        scenes = 0
        deadline = time.monotonic() + 60
        # Until the frames show the world stepping: a quick machine runs the 3 evaluations in
        # a third of a second, all 10 frames may come while the world waits for its agents.
        while (len(frames) < 10 or len(evaluations) < 3 or not scenes
               or frames[-1]["step"] <= frames[0]["step"]):
            assert time.monotonic() < deadline, (len(frames), len(evaluations), scenes, [
                f["step"] for f in frames[-3:]])
            msg = ws.recv(timeout=30)
            if isinstance(msg, str):
                continue
            assert msg[0] == 1  # message data: subscription id, log time, payload
            sid, _log_time = struct.unpack_from("<IQ", msg, 1)
            topic = subs[sid]
            if topic == "/arena":
                scenes += 1
                assert b"robot_1" in msg
            elif topic == "/swarm/state":
                frames.append(json.loads(msg[13:]))
            else:
                evaluations.append(json.loads(msg[13:]))
    first, last = frames[0], frames[-1]
    assert len(first["robots"]) == ROBOTS and last["step"] > first["step"]
    assert last["time"] > first["time"]
    moved = [(a["x"], a["y"]) != (b["x"], b["y"])
             for a, b in zip(first["robots"], last["robots"], strict=True)]
    assert any(moved), (first["robots"], last["robots"])
    for r in last["robots"]:
        assert len(r["rays"]) == 9 and all(0.0 <= p <= 1.0 for p in r["proximity"])
        assert all(set(ray) == {"x0", "y0", "x1", "y1"} for ray in r["rays"])
        assert max(abs(r["x"]), abs(r["y"])) < 0.5
    assert {e["robot"] for e in evaluations} <= set(range(ROBOTS))
    assert all(0.0 <= e["fitness"] <= 1.0 and e["kind"] in ("candidate", "reevaluation")
               for e in evaluations)


def test_the_page_shows_the_robots_moving_in_a_real_browser(processes, tmp_path) -> None:
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), (
        f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium; "
        f".ci/run does it)")
    _swarm(processes)
    _, url, _ = _viewer(processes)
    shot = tmp_path / "view.png"
    early: list[dict] = []

    def history() -> bool:  # evaluations finished before the page is opened
        with urllib.request.urlopen(url + "evaluations.json", timeout=5) as r:
            early[:] = json.loads(r.read())
        return len(early) >= 3

    wait_for(history, 60, "evaluations before the page opens")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 620})
            page.goto(url)
            page.wait_for_function("window.swarmView && window.swarmView.frames >= 3 && "
                                   "window.swarmView.evaluations.length >= 3", timeout=60_000)
            before = page.evaluate("window.swarmView.frame")
            n = page.evaluate("window.swarmView.frames")
            page.wait_for_function(f"window.swarmView.frames >= {n + 20}", timeout=60_000)
            after = page.evaluate("window.swarmView.frame")
            curve = page.evaluate("window.swarmView.evaluations")
            status = page.inner_text("#status")
            page.screenshot(path=str(shot))
        finally:
            browser.close()
    assert after["step"] > before["step"]
    assert any((a["x"], a["y"]) != (b["x"], b["y"])
               for a, b in zip(before["robots"], after["robots"], strict=True))
    assert f"{ROBOTS} robots" in status and "pso" in status, status
    # The page opened late still plots the evaluations from before (and each once).
    keys = [(e["robot"], e["evaluation"]) for e in curve]
    assert {(e["robot"], e["evaluation"]) for e in early} <= set(keys)
    assert len(keys) == len(set(keys))
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    if os.environ.get("SWARM_VIEW_SHOT"):
        shutil.copyfile(shot, os.environ["SWARM_VIEW_SHOT"])


def test_run_with_view_starts_and_stops_a_viewer(ros_env, tmp_path) -> None:
    import socket

    ports = []
    for _ in range(2):  # two free ports (released again for the run's viewer to take)
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    out = tmp_path / "run"
    runner = subprocess.Popen(
        [sys.executable, "-m", "swarmlab", "run", "--robots", "2", "--particles", "2",
         "--iterations", "2", "--final-evaluations", "2", "--evaluation-steps", "30",
         "--no-record", "--quiet", "--view", "--view-ports", f"{ports[0]},{ports[1]}",
         "--out", str(out)], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        stdout, stderr = runner.communicate(timeout=240)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    text = (stdout + stderr).decode(errors="replace")
    assert runner.returncode == 0, text
    assert f"live view: http://127.0.0.1:{ports[0]}/" in text
    assert json.loads((out / "result.json").read_text())["status"] == "completed"
    log = (out / "logs" / "view.log").read_text()
    assert f"ws://127.0.0.1:{ports[1]}" in log
    viewer = pids(out)["view"]
    assert not alive(viewer)
