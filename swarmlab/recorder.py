"""The recorder: every message of a run's topics into a ROS 2 bag (MCAP), as it arrives.

    python -m swarmlab.recorder --bag RUN_DIR/bag --robots N [--particles P]
        [--record all|learning] [--info RUN_DIR/run_info.yaml] [--flush-every 1.0]

Subscriptions are raw: the serialised bytes go into the bag untouched, once they are known
to decode as the topic's declared type (below). The first message of
the bag is `/run/info` (swarm_msgs/RunInfo from --info, logged at time 0), also published
latched on /run/info for live inspectors. Topic sets (see `recorded_topics`):

  learning  /run/info, /robot_<i>/evaluation, /pso/particle_<j>/best (PSO), /world/status
  all       learning + /robot_<i>/proximity, /robot_<i>/wheels, /world/poses, /clock

Nothing is lost to a slow recorder: its readers keep every message DDS delivered until it
takes them (keep-all), and with `--record all` it publishes its progress on
/recorder/progress (rosgraph_msgs/Clock: the simulated time up to which it has written
every scan and /clock), which a lockstep world keeps within 50 steps of
(`sim_server.pacing`): a recorder starved of CPU slows the run instead of losing the oldest
messages. A stopped recorder (SIGSTOP) holds the run for the world's `recorder_timeout`
(10 s), after which the world steps on without it.

Nothing is missed at the start: the recorder says it records (its first progress, repeated
every 0.25 s) only once it sees every agent's command and Evaluation publishers, and reads the
scans only from then on; `./swarm run`'s world waits for that before its first step
(`await_recorder`; with `--record all` also for the recorder's scan readers). With
`--record learning` its progress is the end of time: nothing per step to fall behind on.
At the close, `./swarm run` checks the bag's Evaluations against those its monitor received
(`swarmlab.bag.record.recording_report`): a bag that misses any is marked incomplete.

What is not written: bytes that do not decode as the topic's type (a foreign participant's
other message type on our topic name, garbage, a truncated message). They are counted per
topic, warned of (rate-limited, naming the topic), and the first few per topic are kept in
`BAG/undecodable.jsonl` (topic, type, size, the simulated time they came at, the bytes in
hex). Kept beside the bag, not in it: so every message in the bag decodes as its topic's
type for every reader (and `ros2 bag play` never replays foreign bytes into a live graph),
the bag's topics stay those of the run, and a flood costs a counter, not the bag's size.
Decoding: the per-step types (scans, commands, /clock, /world/poses, /world/applied:
hundreds a second) are checked by their layout (`swarm_ros.cdr` for scans and commands; a
few microseconds a message, against the recorder's 70-85); what is not in that plain
form, and the low-rate topics, must decode with both rclpy's deserialize_message (what a
ROS subscriber decodes with) and rosbags' deserialiser (what the bag tools read with; it
also refuses trailing bytes, which rclpy accepts), see `swarmlab.bag.record`.

What is missing: the recorder follows the step sequence of each robot's scans and of
/clock, and notes every gap (steps it never received: a recorder stopped past the world's
`recorder_timeout` loses what the publishers' history no longer holds), with a warning. At
its close (and at each flush that has news) it writes `BAG/recording.json`: the messages
and last step of each paced topic, the gaps (steps, sim-time window), the steps missing
and the undecodable counts per topic; `swarmlab.bag.record.recording_report` reads it for
the run's result.json.

Time axis: a message is logged at its own simulated time, read from the first bytes of its
CDR payload (every recorded type but DiagnosticStatus starts with a Header or a Time);
/world/status at the world time it reports. So the bag's time axis is the run's simulated
time from 0, the same on every machine and at any real-time factor.

Crash safety: SIGINT and SIGTERM close the bag (exit 0) once what is still in flight has
arrived (quiet for 0.2 s, at most 1 s). Every `--flush-every` wall seconds the MCAP chunk
under way is written out, so after a SIGKILL everything up to the last flush can be
recovered with `./swarm bag repair`. Every chunk carries the CRC of its records
(`swarmlab.bag.writer`), so `./swarm bag verify` can tell an intact bag from a damaged one.
A write that fails (a full disk) stops the recorder at once with one line saying so (exit
1); the file then ends where the failed write left it, and `./swarm bag repair --out DIR`
recovers it onto another disk.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import signal
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from swarm_msgs.msg import RunInfo

from sim_server.world.config import WorldConfig
from swarm_ros import topics as t
from swarm_ros.topics import LATCHED, PROGRESS_QOS, RECORDER_PROGRESS, RUN_INFO
from swarmlab.bag.definitions import lab_typestore
from swarmlab.bag.errors import BagError
from swarmlab.bag.record import (
    PROXIMITY,
    RECORDING_FILE,
    UNDECODABLE_FILE,
    StepTracker,
    check_payload,
    clock_step,
    missing_steps,
)
from swarmlab.bag.writer import BagWriter, offered_qos

__all__ = ["RecordedTopic", "Recorder", "load_run_info", "main", "recorded_topics"]

_RUN_INFO_FIELDS = {"run_id": str, "seed": int, "algorithm": str, "robots": int,
                    "config_yaml": str, "git_commit": str, "versions_yaml": str}
_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
_STAMP = {0: struct.Struct(">iI"), 1: struct.Struct("<iI")}  # by the CDR endianness byte
_PROGRESS_EVERY = 16  # paced messages between progress reports (4 robots: ~3 steps)
_HEARTBEAT = 0.25  # s between repeats of the latest progress
_END_OF_TIME = 2**31 - 1  # s: the progress of a recorder with nothing paced (never behind)
_KEEP_UNDECODABLE = 10  # per topic, in undecodable.jsonl
_KEEP_BYTES = 4096  # of each of them


@dataclass(frozen=True)
class RecordedTopic:
    """A topic of the run and the QoS its publisher offers."""

    name: str
    msgtype: str  # e.g. "swarm_msgs/msg/ProximityScan"
    depth: int = 100
    transient_local: bool = True


def recorded_topics(robots: int, particles: int, record: str) -> list[RecordedTopic]:
    """The topics of a run, in recording order (without /run/info, which the recorder writes)."""
    if record not in ("all", "learning"):
        raise ValueError(f"record = {record!r}: expected 'all' or 'learning'")
    out = [RecordedTopic(t.evaluation_topic(i), "swarm_msgs/msg/Evaluation")
           for i in range(robots)]
    out += [RecordedTopic(t.particle_topic(j), "swarm_msgs/msg/ParticleBest")
            for j in range(particles)]  # the learner's exchange channels (PSO: particles)
    out.append(RecordedTopic(t.STATUS, _STATUS, depth=10, transient_local=False))
    out.append(RecordedTopic(t.INCIDENTS, "swarm_msgs/msg/Incident"))  # what the world refused
    if record == "all":
        out += [RecordedTopic(t.proximity_topic(i), "swarm_msgs/msg/ProximityScan")
                for i in range(robots)]
        out += [RecordedTopic(t.wheels_topic(i), "swarm_msgs/msg/WheelSpeeds")
                for i in range(robots)]
        out.append(RecordedTopic(t.POSES, "geometry_msgs/msg/PoseArray"))
        # What drove each robot, whoever sent it: the bag's record of what happened.
        out.append(RecordedTopic(t.APPLIED, "swarm_msgs/msg/AppliedCommands"))
        out.append(RecordedTopic("/clock", "rosgraph_msgs/msg/Clock", depth=10,
                                 transient_local=False))
    return out


def load_run_info(path: Path | None, robots: int, bag: Path) -> dict[str, Any]:
    """RunInfo's fields from run_info.yaml (defaults without one); errors name the bad key."""
    info: dict[str, Any] = {"run_id": bag.resolve().parent.name, "seed": 0, "algorithm": "",
                            "robots": robots, "config_yaml": "", "git_commit": "unknown",
                            "versions_yaml": ""}
    if path is None:
        return info
    try:
        given = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read the run info {path}: {exc}") from None
    if not isinstance(given, dict):
        raise BagError(f"run info {path}: expected a mapping of RunInfo fields, got "
                       f"{type(given).__name__}")
    for key, value in given.items():
        kind = _RUN_INFO_FIELDS.get(key)
        if kind is None:
            raise BagError(f"run info {path}: unknown key {key!r}; RunInfo has "
                           f"{', '.join(_RUN_INFO_FIELDS)}")
        if kind is str and not isinstance(value, str):  # a nested mapping: store it as YAML
            value = yaml.safe_dump(value, sort_keys=False) if isinstance(value, dict | list) \
                else str(value)
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise BagError(f"run info {path}: {key} = {value!r}, expected an integer")
        info[key] = value
    return info


def _serialise_run_info(info: dict[str, Any]) -> bytes:
    """RunInfo as CDR with zeroed padding (rclpy leaves padding bytes uninitialised), so
    the bag's first message is the same bytes for the same run."""
    store = lab_typestore()
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    msg = t["swarm_msgs/msg/RunInfo"](header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                                      **info)
    return bytes(store.serialize_cdr(msg, "swarm_msgs/msg/RunInfo"))


@functools.cache
def _message_class(msgtype: str) -> Any:
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _control_period_ns(info: dict[str, Any]) -> int:
    """The world's control period (ns) from the run's configuration, else its default."""
    period = WorldConfig().control_period
    try:
        config = yaml.safe_load(info.get("config_yaml") or "") or {}
    except yaml.YAMLError:
        config = {}
    world = config.get("world") if isinstance(config, dict) else None
    value = world.get("control_period") if isinstance(world, dict) else None
    if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
        period = float(value)
    return max(1, round(period * 1e9))


class Recorder(Node):
    """Subscribes raw to every topic and writes each message into `bag` at its sim time."""

    def __init__(self, bag: BagWriter, topics: list[RecordedTopic], info: dict[str, Any],
                 flush_every: float = 1.0, robots: int = 0, gate_timeout: float = 60.0) -> None:
        super().__init__("recorder", start_parameter_services=False)
        self.bag, self.flush_every = bag, flush_every
        self.latest = 0  # the latest simulated time seen (ns)
        self.counts: dict[str, int] = {}
        self.total = 0  # messages written
        self.failed: BagError | None = None  # a write failed (disk full): stop recording
        self.undecodable: dict[str, int] = {}  # topic -> messages not written: not its type
        self._store = lab_typestore()
        self._period_ns = _control_period_ns(info)
        self._news = False  # a gap or an undecodable message since recording.json was written
        self._last_flush = time.monotonic()
        self._cpu0, self._wall0 = time.process_time(), time.monotonic()
        run_info = RunInfo(**info)  # header stamp 0: the run's start
        conn = bag.add_topic(RUN_INFO, "swarm_msgs/msg/RunInfo", [offered_qos(1, True)])
        self.connections = {RUN_INFO: conn}
        for topic in topics:
            self.connections[topic.name] = bag.add_topic(
                topic.name, topic.msgtype, [offered_qos(topic.depth, topic.transient_local)])
        bag.write(conn, 0, _serialise_run_info(info))
        self.counts[RUN_INFO] = 1
        bag.flush()
        self.info_pub = self.create_publisher(RunInfo, RUN_INFO, LATCHED)
        self.info_pub.publish(run_info)
        # The world starts stepping once its scan topics have their readers, this recorder's
        # included (extra_subscribers). So the scan subscriptions come last, when every
        # agent's publishers are matched: then no command of step 0 onwards can be missed
        # (transient-local history covers only 100 messages; a short run can be over before
        # a late discovery).
        scans = {t.proximity_topic(i) for i in range(robots)}
        agents = {name for i in range(robots) for name in (t.wheels_topic(i),
                                                            t.evaluation_topic(i))}
        self._gated = [topic for topic in topics if topic.name in scans]
        self._awaited: list[Any] = []
        for topic in topics:
            if topic.name not in scans:
                sub = self._subscribe(topic)
                if topic.name in agents:
                    self._awaited.append(sub)
        # Progress: the latest stamp written on each of the world's per-step topics (the
        # scans and /clock); their minimum goes out every `_PROGRESS_EVERY` of them.
        paced = {t.proximity_topic(i) for i in range(robots)} | {"/clock"}
        self._paced = {self.connections[topic.name].id: -1 for topic in topics
                       if topic.name in paced}
        # The step sequence of each of them (scans from step 0; /clock from its first).
        self._steps = {self.connections[topic.name].id: StepTracker(
            topic.name, from_zero=topic.msgtype == PROXIMITY) for topic in topics
            if topic.name in paced}
        self._until_progress = _PROGRESS_EVERY
        self.progress_pub = self.create_publisher(Clock, RECORDER_PROGRESS, PROGRESS_QOS)
        self.progress = Clock()
        if not self._paced:  # nothing per step to record: never behind
            self.progress.clock.sec = _END_OF_TIME
        self._gate_timeout = gate_timeout
        self._gate_deadline = time.monotonic() + gate_timeout
        self._gate: Any = self.create_timer(0.02, self._open_gate)
        self.create_timer(min(flush_every, 1.0), self.maybe_flush)  # also when all is quiet

    def _subscribe(self, topic: RecordedTopic) -> Any:
        # A transient-local reader gets the publisher's history (depth 100) on matching;
        # a volatile publisher (/clock, /world/status) needs a volatile reader. Keep-all:
        # a message DDS has received waits until this process takes it (a keep-last reader
        # would drop the oldest while Python lags; measured: a reader 1 s behind kept 451
        # of 2000), and the world keeps within reach of this recorder's progress
        # (sim_server.pacing), so the writers' history never runs out.
        durability = (DurabilityPolicy.TRANSIENT_LOCAL if topic.transient_local
                      else DurabilityPolicy.VOLATILE)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=durability)
        handler = self._on_status if topic.msgtype == _STATUS else self._on_stamped
        conn = self.connections[topic.name]
        self.counts[topic.name] = 0
        return self.create_subscription(_message_class(topic.msgtype), topic.name,
                                        functools.partial(handler, conn), qos, raw=True)

    def _open_gate(self) -> None:
        """Subscribe to the scan topics once every agent publisher is matched (or, logged,
        after the gate timeout: then record what comes), and say so on /recorder/progress
        from then on (a world with `await_recorder` waits for it; the topic is volatile, so
        a world that comes later hears the next one, within `_HEARTBEAT` s)."""
        ready = all(sub.get_publisher_count() > 0 for sub in self._awaited)
        if not ready and time.monotonic() < self._gate_deadline:
            return
        if not ready:
            missing = [sub.topic_name for sub in self._awaited if not sub.get_publisher_count()]
            self.get_logger().warning(
                f"not every agent publisher was matched within {self._gate_timeout} s (none "
                f"on {', '.join(missing)}); recording anyway")
        self._gate.cancel()
        self.destroy_timer(self._gate)
        for topic in self._gated:
            self._subscribe(topic)
        self._gated = []
        self._heartbeat()  # recording from here on: the world may wait for it (time 0)
        self.create_timer(_HEARTBEAT, self._heartbeat)

    def _heartbeat(self) -> None:
        """The latest progress again (the same value: a recorder that stopped writing still
        shows no progress to the world's pacing)."""
        if self.failed is None:
            self.progress_pub.publish(self.progress)

    def _decode(self, msgtype: str, data: bytes) -> Any:
        """Decode with rclpy and with rosbags; raises if either refuses."""
        deserialize_message(data, _message_class(msgtype))
        return self._store.deserialize_cdr(data, msgtype)

    def _on_stamped(self, conn: Any, data: bytes) -> None:
        ok, step = check_payload(conn.msgtype, data, self._decode)
        if not ok or len(data) < 12:  # (every decodable stamped type has a stamp)
            self._reject(conn, data)
            return
        sec, nsec = _STAMP[data[1] & 1].unpack_from(data, 4)
        stamp = max(0, sec * 1_000_000_000 + nsec)
        if stamp > self.latest:
            self.latest = stamp
        self._write(conn, stamp, data)
        if conn.id in self._paced:
            gap = self._steps[conn.id].see(
                step if step >= 0 else clock_step(stamp, self._period_ns), stamp)
            if gap is not None:
                self._news = True
                self.get_logger().warning(
                    f"{gap.topic}: steps {gap.first}-{gap.last} never arrived ({gap.steps} "
                    f"steps before t = {gap.before_ns * 1e-9:.3f} s): the record misses them",
                    throttle_duration_sec=5.0)
            self._paced[conn.id] = stamp
            self._until_progress -= 1
            if self._until_progress <= 0:
                self.publish_progress()

    def publish_progress(self) -> None:
        """The simulated time up to which every scan and /clock is written (once there is
        one of each)."""
        self._until_progress = _PROGRESS_EVERY
        done = min(self._paced.values())
        if done >= 0 and self.failed is None:
            self.progress.clock.sec, self.progress.clock.nanosec = divmod(done, 1_000_000_000)
            self.progress_pub.publish(self.progress)

    def _on_status(self, conn: Any, data: bytes) -> None:
        stamp = self.latest  # once a second: cheap enough to decode for the world's time
        try:
            status = deserialize_message(data, DiagnosticStatus)
            self._store.deserialize_cdr(data, _STATUS)
        except Exception:  # not a DiagnosticStatus
            self._reject(conn, data)
            return
        for kv in status.values:
            if kv.key == "time":
                try:
                    stamp = max(0, round(float(kv.value) * 1e9))
                except ValueError:
                    pass
                break
        self._write(conn, stamp, data)

    def _reject(self, conn: Any, data: bytes) -> None:
        """A message that does not decode as its topic's type: counted, the first few kept in
        undecodable.jsonl, never written into the bag."""
        topic = conn.topic
        n = self.undecodable.get(topic, 0) + 1
        self.undecodable[topic] = n
        self._news = True
        self.get_logger().warning(
            f"{topic}: {len(data)} bytes that do not decode as {conn.msgtype} (a foreign "
            f"publisher?): not recorded ({sum(self.undecodable.values())} so far, counted in "
            f"{RECORDING_FILE})", throttle_duration_sec=5.0)
        if n > _KEEP_UNDECODABLE:
            return
        line = {"topic": topic, "type": conn.msgtype, "after_s": self.latest * 1e-9,
                "bytes": len(data), "hex": bytes(data[:_KEEP_BYTES]).hex()}
        try:
            with (self.bag.path / UNDECODABLE_FILE).open("a") as f:
                f.write(json.dumps(line) + "\n")
        except OSError:
            pass  # the count still goes into recording.json

    def recording(self, closed: bool) -> dict[str, Any]:
        """What recording.json holds: the paced topics' steps, the gaps, the undecodable."""
        gaps = [g for tracker in self._steps.values() for g in tracker.gaps]
        return {"closed": closed, "messages": self.total, "topics": dict(self.counts),
                "paced": {tr.topic: tr.as_dict() for tr in self._steps.values()},
                "missing_steps": missing_steps(gaps),
                "gaps": [g.as_dict() for g in sorted(gaps, key=lambda g: (g.first, g.topic))],
                "undecodable": dict(sorted(self.undecodable.items())),
                "undecodable_kept": UNDECODABLE_FILE if self.undecodable else None}

    def write_recording(self, closed: bool = False) -> None:
        """Write recording.json into the bag folder (whole, or not at all)."""
        self._news = False
        path = self.bag.path / RECORDING_FILE
        try:
            partial = path.with_suffix(".json.part")
            partial.write_text(json.dumps(self.recording(closed), indent=1))
            partial.replace(path)
        except OSError as exc:
            self.get_logger().warning(f"cannot write {path}: {exc}")

    def _write(self, conn: Any, stamp: int, data: bytes) -> None:
        if self.failed is not None:
            return
        try:
            self.bag.write(conn, stamp, data)
        except BagError as exc:
            self.failed = exc
            return
        self.counts[conn.topic] += 1
        self.total += 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if self.failed is None and now - self._last_flush >= self.flush_every:
            self._last_flush = now
            try:
                self.bag.flush()
            except BagError as exc:
                self.failed = exc
            if self._news:
                self.write_recording()

    def summary(self) -> str:
        total = sum(self.counts.values())
        size = self.bag.file.stat().st_size if self.bag.file.exists() else 0
        cpu, wall = time.process_time() - self._cpu0, time.monotonic() - self._wall0
        gaps = [g for tracker in self._steps.values() for g in tracker.gaps]
        missing = (f"; {missing_steps(gaps)} steps never arrived ({len(gaps)} gaps, see "
                   f"{RECORDING_FILE})" if gaps else "")
        foreign = (f"; not recorded: {sum(self.undecodable.values())} messages that do not "
                   f"decode ({', '.join(f'{k} {v}' for k, v in self.undecodable.items())})"
                   if self.undecodable else "")
        return (f"recorded {total} messages on {sum(1 for c in self.counts.values() if c)} "
                f"topics, {size / 1e6:.1f} MB, to {self.bag.path}; CPU {cpu:.1f} s in "
                f"{wall:.1f} s ({100 * cpu / max(wall, 1e-9):.0f}% of a core){missing}{foreign}")


class _Stop:
    """SIGINT / SIGTERM ask the recorder to stop; it then drains what is still in flight."""

    def __init__(self) -> None:
        self.requested: float | None = None
        self.now = False  # a second signal: stop at once

    def __call__(self, signum: int, frame: Any) -> None:
        if self.requested is not None:
            self.now = True
        self.requested = time.monotonic()


def _spin(executor: Any, recorder: Recorder, stop: _Stop, drain: float = 1.0) -> None:
    """Spin until a stop signal, then on until nothing arrived for 0.2 s (at most `drain` s):
    the world's last step is still on its way when every process gets SIGINT at once.
    Back in Python every 0.2 s, as the C++ events executor never returns on its own."""
    never: Future = Future()
    while rclpy.ok() and not stop.now and recorder.failed is None:
        before = recorder.total
        executor.spin_until_future_complete(never, timeout_sec=0.2)
        if stop.requested is not None:
            quiet = recorder.total == before
            if quiet or time.monotonic() - stop.requested > drain:
                break


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m swarmlab.recorder",
                                description="Record a run's topics into a ROS 2 bag (MCAP).")
    p.add_argument("--bag", required=True, help="bag directory to create (must not exist)")
    p.add_argument("--robots", type=int, required=True, help="robots in the run")
    p.add_argument("--particles", type=int, default=0,
                   help="exchange channels /pso/particle_<j>/best to record (PSO: its "
                        "particles; 0: none)")
    p.add_argument("--record", choices=["all", "learning"], default="all",
                   help="topic set (default all)")
    p.add_argument("--info", help="run_info.yaml with the RunInfo fields")
    p.add_argument("--flush-every", type=float, default=1.0,
                   help="wall seconds between flushes to disk (default 1)")
    p.add_argument("--no-compress", action="store_true", help="no zstd chunk compression")
    p.add_argument("--executor", choices=["events", "single"], default="events",
                   help="rclpy executor (default: the C++ events executor)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.robots < 1 or args.particles < 0 or args.flush_every <= 0:
        print("recorder: expected --robots >= 1, --particles >= 0, --flush-every > 0",
              file=sys.stderr)
        return 2
    bag_path = Path(args.bag)
    try:
        info = load_run_info(Path(args.info) if args.info else None, args.robots, bag_path)
        topics = recorded_topics(args.robots, args.particles, args.record)
        bag = BagWriter(bag_path, compress=not args.no_compress)
    except BagError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 2

    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    # Our own handlers (also where a shell started us with SIGINT ignored): a signal asks for
    # a drained stop instead of rclpy's immediate shutdown of the context.
    stop = _Stop()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    rclpy.init(args=["python"], signal_handler_options=SignalHandlerOptions.NO)
    recorder: Recorder | None = None
    failed: BagError | None = None
    try:
        recorder = Recorder(bag, topics, info, args.flush_every, robots=args.robots)
        if args.executor == "events":
            from rclpy.experimental import EventsExecutor

            executor: Any = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        _spin(executor, recorder, stop)
        failed = recorder.failed
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:  # the run info could not be written
        failed = exc
    finally:
        try:
            bag.close()
        except BagError as exc:
            failed = failed or exc
        if recorder is not None:
            recorder.write_recording(closed=failed is None)
            print(f"[recorder] {recorder.summary()}", file=sys.stderr, flush=True)
            recorder.destroy_node()
        rclpy.try_shutdown()
    if failed is not None:
        print(f"recorder: {failed}: recording stopped; the bag ends where the failed write "
              f"left it. Free space, then recover it with ./swarm bag repair {bag_path} "
              f"(--out DIR writes the recovered bag elsewhere)", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
