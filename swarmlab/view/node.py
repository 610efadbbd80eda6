"""`./swarm view`: stream a running world to a browser, over Foxglove's WebSocket protocol.

    ./swarm view [--domain N] [--port 8765] [--http-port 8080] [--rate 20]

A ROS node like any other on the run's domain. It reads the world's `/world/snapshot`
(poses and scans of one step, which the world publishes at most `snapshot_rate` times a
wall second and only while someone subscribes) rather than every step's poses and scans:
those come at the lockstep rate, thousands a second, and receiving them took the viewer
more CPU than drawing. Its reader is best effort with a history of one, and it never spins
an executor: every 1/rate s it takes the newest snapshot and every new Evaluation.
`./swarm bench lockstep --viewer` measures what it costs the lockstep. Robots are found
from the snapshot.

It serves, with the Foxglove SDK (a well-kept implementation of the protocol Foxglove
speaks; nothing of ours on the wire):
  /arena               foxglove.SceneUpdate: walls, robots, headings, IR rays by proximity
  /swarm/state         JSON: the frame of `scene.ViewState.frame` (poses, rays, evaluation),
                       schema `scene.FRAME_SCHEMA` (jsonschema, "swarmlab.ViewFrame")
  /swarm/evaluations   JSON: one message per finished evaluation / episode (for Plot),
                       schema `scene.EVALUATION_SCHEMA` ("swarmlab.EvaluationPoint")
and, on --http-port, a page of our own (swarmlab/view/page/index.html) that speaks the same
protocol: the arena from above and a live learning curve, for people without Foxglove.

The SDK's server listens on a loopback port of its own; --port is `front.Front`'s, which
relays to it and lets clients in under either name of the protocol: `foxglove.sdk.v1` (the
SDK's: Foxglove) or `foxglove.websocket.v1` (the published spec's: Lichtblick, older
Foxglove Studio, scripts). The SDK itself takes only the first; front.py says why a relay.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from swarmlab.view.front import Front
from swarmlab.view.scene import (
    EVALUATION_SCHEMA,
    FRAME_SCHEMA,
    EvaluationPoint,
    ViewState,
    scene_update,
)

__all__ = ["add_view_arguments", "view_main"]

PAGE = Path(__file__).resolve().parent / "page"


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--domain", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: the environment's)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1; 0.0.0.0 for other hosts)")
    p.add_argument("--port", type=int, default=8765,
                   help="Foxglove WebSocket port (default 8765; 0: any free port)")
    p.add_argument("--http-port", type=int, default=8080,
                   help="port of the page (default 8080; 0: any free port)")
    p.add_argument("--no-page", action="store_true", help="serve only the WebSocket")
    p.add_argument("--rate", type=float, default=20.0,
                   help="frames per second sent to viewers (default 20)")
    p.add_argument("--arena-size", type=float, default=None,
                   help="arena side in m (default: the world's arena_size parameter)")
    p.add_argument("--robots", type=int, default=0,
                   help="subscribe to robots 0..N-1's evaluations at once (default: as the "
                        "snapshots show them)")
    p.add_argument("--for", dest="duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this many wall seconds (default: until interrupted)")


def _check(args: argparse.Namespace) -> str | None:
    """A one-line complaint about the flags, or None."""
    for name in ("port", "http_port"):
        v = getattr(args, name)
        if not 0 <= v <= 65535:
            return f"--{name.replace('_', '-')} {v}: expected a TCP port in 1-65535 (0: any)"
    if not (0.5 <= args.rate <= 100.0):
        return f"--rate {args.rate}: expected 0.5 to 100 frames per second"
    if args.arena_size is not None and not (0.3 <= args.arena_size <= 10.0):
        return f"--arena-size {args.arena_size}: expected 0.3 to 10 m (the world's range)"
    if not 0 <= args.robots <= 64:
        return f"--robots {args.robots}: expected 0 to 64 (the world's limit)"
    if args.duration is not None and not args.duration > 0:
        return f"--for {args.duration}: expected a positive number of seconds"
    return None


class _Page(SimpleHTTPRequestHandler):
    """Serves the page's folder, and /config.json (where the WebSocket is)."""

    config: bytes = b"{}"
    state: ViewState | None = None
    lock = threading.Lock()

    def do_GET(self) -> None:
        path = self.path.split("?")[0]
        if path == "/config.json":
            self._json(self.config)
        elif path == "/evaluations.json":  # the curve so far, for a page opened late
            with self.lock:
                points = [] if self.state is None else list(self.state.evaluations)
            self._json(json.dumps([e.as_dict() for e in points]).encode())
        else:
            super().do_GET()

    def _json(self, body: bytes) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:  # quiet
        return


def _serve_page(host: str, port: int, ws_port: int, state: ViewState) -> ThreadingHTTPServer:
    handler = partial(_Page, directory=str(PAGE))
    _Page.config = json.dumps({"ws_port": ws_port}).encode()
    _Page.state = state
    server = ThreadingHTTPServer((host, port), handler)
    threading.Thread(target=server.serve_forever, name="view-page", daemon=True).start()
    return server


class Viewer:
    """The ROS side: takes the newest snapshot and every new Evaluation at each frame (no
    executor, no callbacks)."""

    def __init__(self, node: Any, state: ViewState) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from swarm_msgs.msg import WorldSnapshot

        from swarm_ros.topics import QOS, SNAPSHOT

        self.node, self.state = node, state
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                            history=HistoryPolicy.KEEP_LAST,
                            durability=DurabilityPolicy.VOLATILE)
        self.history = QOS  # evaluations: every one, and those before we came
        self.snapshots = node.create_subscription(WorldSnapshot, SNAPSHOT, lambda _m: None,
                                                  latest)
        self.evaluation_subs: list[Any] = []

    def add_robots(self, robots: int) -> None:
        from swarm_msgs.msg import Evaluation

        from swarm_ros.topics import evaluation_topic

        while len(self.evaluation_subs) < robots:
            self.evaluation_subs.append(self.node.create_subscription(
                Evaluation, evaluation_topic(len(self.evaluation_subs)), lambda _m: None,
                self.history))  # never called: messages are taken, not spun

    def poll(self) -> list[EvaluationPoint]:
        """Take what arrived since the last poll; the evaluations that finished."""
        snap = None
        sub = self.snapshots
        while (got := sub.handle.take_message(sub.msg_type, False)) is not None:
            snap = got[0]
        if snap is not None:
            poses = np.asarray(snap.poses, dtype=np.float64).reshape(-1, 3)
            proximity = np.asarray(snap.proximity, dtype=np.float64).reshape(len(poses), -1)
            stamp = snap.header.stamp
            self.state.on_poses(stamp.sec + stamp.nanosec * 1e-9, poses)
            for i, p in enumerate(proximity):
                self.state.on_scan(i, snap.step, p)
            self.add_robots(len(poses))
        done: list[EvaluationPoint] = []
        for evaluations in self.evaluation_subs:
            while (got := evaluations.handle.take_message(evaluations.msg_type, False)):
                e = got[0]
                point = EvaluationPoint(robot=int(e.robot), evaluation=int(e.evaluation),
                                        kind=e.kind, iteration=int(e.iteration),
                                        fitness=float(e.fitness),
                                        end=e.end.sec + e.end.nanosec * 1e-9)
                self.state.on_evaluation(point, e.algorithm)
                done.append(point)
        return done


def _arena_size(node: Any, client: Any, timeout: float) -> float | None:
    """The world's `arena_size` parameter through its parameter service (the way `ros2 param
    get` asks), or None while the world's services are not there."""
    import rclpy

    if not client.services_are_ready():
        return None
    future = client.get_parameters(["arena_size"])
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    result = future.result() if future.done() else None
    if result is None or not result.values:
        return None
    return float(result.values[0].double_value) or None


def view_main(args: argparse.Namespace) -> int:
    problem = _check(args)
    if problem:
        print(f"swarm view: {problem}", file=sys.stderr)
        return 2
    import foxglove
    import rclpy
    from foxglove.channels import SceneUpdateChannel
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.signals import SignalHandlerOptions

    from sim_server.settings import NODE_NAME

    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    try:  # on loopback only: clients come in through the front
        server = foxglove.start_server(name="swarm lab", host="127.0.0.1", port=0)
    except Exception as exc:  # the SDK raises its own error types
        print(f"swarm view: cannot start the Foxglove server: {exc}", file=sys.stderr)
        return 2
    try:
        front = Front(args.host, args.port, server.port)
    except OSError as exc:
        server.stop()
        print(f"swarm view: cannot serve on {args.host}:{args.port}: {exc.strerror}",
              file=sys.stderr)
        return 2
    page = None
    state = ViewState(arena_size=args.arena_size or 1.0)
    try:
        if not args.no_page:
            try:
                page = _serve_page(args.host, args.http_port, front.port, state)
            except OSError as exc:
                print(f"swarm view: cannot serve the page on {args.host}:{args.http_port}: "
                      f"{exc.strerror}", file=sys.stderr)
                return 2
        rclpy.init(domain_id=args.domain, signal_handler_options=SignalHandlerOptions.NO)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _stop)
        node = rclpy.create_node("swarm_view", start_parameter_services=False)
        viewer = Viewer(node, state)
        viewer.add_robots(args.robots)
        arena = SceneUpdateChannel("/arena")
        frames = foxglove.Channel("/swarm/state", schema=FRAME_SCHEMA)
        points = foxglove.Channel("/swarm/evaluations", schema=EVALUATION_SCHEMA)
        where = f"http://{args.host}:{page.server_address[1]}/" if page else "(no page)"
        print(f"[view] live view: {where}  Foxglove: open connection "
              f"ws://{args.host}:{front.port}", flush=True)
        known_size = args.arena_size is not None
        params = AsyncParameterClient(node, NODE_NAME)
        next_ask = 0.0
        period = 1.0 / args.rate
        end = None if args.duration is None else time.monotonic() + args.duration
        tick = time.monotonic()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            if not known_size and time.monotonic() >= next_ask:
                size = _arena_size(node, params, 0.5)
                known_size = size is not None
                state.arena_size = size or state.arena_size
                next_ask = time.monotonic() + 2.0
            with _Page.lock:
                done = viewer.poll()
            for point in done:
                points.log(point.as_dict(), log_time=round(point.end * 1e9))
            if state.robots and (arena.has_sinks() or frames.has_sinks()):
                frame = state.frame()
                log_time = round(state.time * 1e9)
                frames.log(frame, log_time=log_time)
                arena.log(scene_update(frame), log_time=log_time)
            tick += period
            stop.wait(max(0.0, tick - time.monotonic()))
            if time.monotonic() - tick > 1.0:  # fell behind: do not sprint to catch up
                tick = time.monotonic()
        node.destroy_node()
        rclpy.try_shutdown()
    finally:
        if page is not None:
            page.shutdown()
            page.server_close()
        server.stop()  # first: its goodbyes to the clients go out through the front
        front.stop()
    return 0
