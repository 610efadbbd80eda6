"""Recording throughput: the bag writer with CRCs against the old path, in the same run.

    ./swarm bench recorder [--messages 200000] [--robots 4] [--flush-messages 1700] [--rounds 3]

The messages are a 4-robot `--record all` run's, serialised once up front as the recorder
gets them from DDS: per 32 ms step a ProximityScan and a WheelSpeeds per robot, the
PoseArray of every robot, /clock; an Evaluation per robot every 626 steps and a
DiagnosticStatus every 31 steps. Each writer gets them as the recorder writes them (write
at the simulated stamp; flush every `--flush-messages`, about one wall second of a run at
x5 real time), then closes the bag. "with CRCs" is `swarmlab.bag.writer.BagWriter` (the
`mcap` package's writer: chunk, data and summary CRCs); "old path" is rosbags' own MCAP
writer as the recorder used it before (no CRCs). Reported: messages/s (wall) and us of CPU
per message of each (best of `--rounds`), their ratio, the bag sizes, and how long
`./swarm bag verify` takes on the new bag.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter

from swarmlab.bag.definitions import lab_typestore, message_definition
from swarmlab.bag.verify import verify_bag
from swarmlab.bag.writer import BagWriter

__all__ = ["main", "measure", "messages"]

STEP_NS = 32_000_000


class OldBagWriter:
    """The recorder's writer before CRCs: rosbags' Writer with its own MCAP storage."""

    def __init__(self, path: Path) -> None:
        self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        assert isinstance(self._writer.storage, McapWriter)
        self._storage = self._writer.storage

    def add_topic(self, topic: str, msgtype: str) -> Connection:
        msgdef, rihs01 = message_definition(msgtype)
        return self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01)

    def write(self, connection: Connection, timestamp: int, data: bytes) -> None:
        self._writer.write(connection, timestamp, data)

    def flush(self) -> None:
        if self._storage.chunk.msgs:
            self._storage.close_chunk()
        self._storage.bio.flush()

    def close(self) -> None:
        self._writer.close()


def messages(n: int, robots: int, seed: int = 0) -> list[tuple[str, str, int, bytes]]:
    """(topic, type, stamp ns, CDR) of the first `n` messages of a recorded run."""
    store = lab_typestore()
    t = store.types
    rng = np.random.default_rng(seed)

    def header(ns: int, frame: str) -> Any:
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def cdr(msg: Any, msgtype: str) -> bytes:
        return bytes(store.serialize_cdr(msg, msgtype))

    out: list[tuple[str, str, int, bytes]] = []
    step = 0
    while len(out) < n:
        ns = step * STEP_NS
        for i in range(robots):
            scan = rng.random(9).astype(np.float32) ** 3
            msg = t["swarm_msgs/msg/ProximityScan"](header=header(ns, f"robot_{i}"), robot=i,
                                                    step=step, proximity=scan)
            out.append((f"/robot_{i}/proximity", "swarm_msgs/msg/ProximityScan", ns,
                        cdr(msg, "swarm_msgs/msg/ProximityScan")))
            left, right = rng.uniform(-1, 1, 2).astype(np.float32)
            cmd = t["swarm_msgs/msg/WheelSpeeds"](header=header(ns, f"robot_{i}"), robot=i,
                                                  step=step, left=left, right=right,
                                                  evaluation=step // 626)
            out.append((f"/robot_{i}/wheels", "swarm_msgs/msg/WheelSpeeds", ns,
                        cdr(cmd, "swarm_msgs/msg/WheelSpeeds")))
            if step % 626 == 625:
                ev = t["swarm_msgs/msg/Evaluation"](
                    header=header(ns, f"robot_{i}"), robot=i, algorithm="pso",
                    kind="candidate", evaluation=step // 626, iteration=0, particle=i,
                    fitness=rng.random(), f_v=rng.random(), f_i=rng.random(), steps=625,
                    start=header(ns - 625 * STEP_NS, "").stamp, end=header(ns, "").stamp,
                    position=rng.normal(size=20))
                out.append((f"/robot_{i}/evaluation", "swarm_msgs/msg/Evaluation", ns,
                            cdr(ev, "swarm_msgs/msg/Evaluation")))
        poses = [t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(h / 2),
                                                          w=np.cos(h / 2)))
            for x, y, h in rng.uniform(-0.5, 0.5, (robots, 3))]
        out.append(("/world/poses", "geometry_msgs/msg/PoseArray", ns,
                    cdr(t["geometry_msgs/msg/PoseArray"](header=header(ns, "arena"),
                                                         poses=poses),
                        "geometry_msgs/msg/PoseArray")))
        clock = t["rosgraph_msgs/msg/Clock"](clock=header(ns, "").stamp)
        out.append(("/clock", "rosgraph_msgs/msg/Clock", ns,
                    cdr(clock, "rosgraph_msgs/msg/Clock")))
        if step % 31 == 0:
            status = t["diagnostic_msgs/msg/DiagnosticStatus"](
                level=0, name="world", message="ok", hardware_id="",
                values=[t["diagnostic_msgs/msg/KeyValue"](key="time", value=f"{ns * 1e-9}")])
            out.append(("/world/status", "diagnostic_msgs/msg/DiagnosticStatus", ns,
                        cdr(status, "diagnostic_msgs/msg/DiagnosticStatus")))
        step += 1
    return out[:n]


def measure(kind: str, batch: list[tuple[str, str, int, bytes]], folder: Path,
            flush_messages: int) -> tuple[float, float, int]:
    """(wall s, CPU s, bag bytes) to write `batch` with the writer `kind` and close it."""
    path = folder / kind
    wall, cpu = time.perf_counter(), time.process_time()
    bag: BagWriter | OldBagWriter = BagWriter(path) if kind == "crc" else OldBagWriter(path)
    conns: dict[str, Connection] = {}
    for k, (topic, msgtype, ns, data) in enumerate(batch):
        conn = conns.get(topic)
        if conn is None:
            conn = conns[topic] = bag.add_topic(topic, msgtype)
        bag.write(conn, ns, data)
        if k % flush_messages == flush_messages - 1:
            bag.flush()
    bag.close()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    size = sum(f.stat().st_size for f in path.iterdir())
    return wall, cpu, size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench recorder", description=__doc__.split(
        "\n\n")[0] if __doc__ else None)
    p.add_argument("--messages", type=int, default=200_000)
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--flush-messages", type=int, default=1700,
                   help="flush every this many messages (default 1700: a wall second of a "
                        "4-robot run at x5 real time)")
    p.add_argument("--rounds", type=int, default=3, help="best of this many (default 3)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    batch = messages(args.messages, args.robots)
    mb = sum(len(m[3]) for m in batch) / 1e6
    print(f"{len(batch)} messages ({mb:.1f} MB of CDR, {args.robots} robots, "
          f"{batch[-1][2] * 1e-9:.0f} s simulated), made in {time.perf_counter() - t0:.1f} s; "
          f"flush every {args.flush_messages} messages; best of {args.rounds}")
    best: dict[str, tuple[float, float, int]] = {}
    folder = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    try:
        for _ in range(args.rounds):
            for kind in ("old", "crc"):  # alternate, so a busy machine hits both alike
                shutil.rmtree(folder / kind, ignore_errors=True)
                result = measure(kind, batch, folder, args.flush_messages)
                if kind not in best or result[1] < best[kind][1]:
                    best[kind] = result
        t = time.perf_counter()
        integrity = verify_bag(folder / "crc")
        verify_s = time.perf_counter() - t
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    n = len(batch)
    print(f"{'writer':<34} {'messages/s':>11} {'us CPU/message':>15} {'bag MB':>8}")
    names = {"old": "old path (rosbags MCAP, no CRCs)", "crc": "with CRCs (mcap writer)"}
    for kind in ("old", "crc"):
        wall, cpu, size = best[kind]
        print(f"{names[kind]:<34} {n / wall:>11.0f} {cpu / n * 1e6:>15.2f} {size / 1e6:>8.2f}")
    ratio = best["crc"][1] / best["old"][1]
    print(f"ratio with/without CRCs: {ratio:.2f} x the CPU per message "
          f"({(best['crc'][1] - best['old'][1]) / n * 1e6:+.2f} us), "
          f"{best['old'][0] / best['crc'][0]:.2f} x the throughput")
    print(f"verify: {integrity.verdict}, {len(integrity.chunks)} chunks in {verify_s:.2f} s "
          f"({n / verify_s:.0f} messages/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
