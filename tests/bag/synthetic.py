"""A bag written without ROS: the real learner cores driven by made-up scans.

Each step, robot i gets a random float32 scan, its learner answers, and the bag gets the
scan, the command (float32, as WheelSpeeds carries it) and every finished Evaluation, all
stamped as the nodes stamp them (step x 32 ms; an Evaluation's start/end from its steps);
with `poses`, also a made-up /world/poses per step. `LegacyBagWriter` writes the way older
lab versions did (rosbags' own MCAP writer: every CRC 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter

from robot_agent.core import pso, qtable
from robot_agent.core.pso_agent import PsoAgent
from robot_agent.core.q_agent import q_agent
from swarmlab.bag.definitions import lab_typestore, message_definition
from swarmlab.bag.writer import BagWriter, offered_qos

PERIOD_NS = 32_000_000


def _time(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store: Any, ns: int, frame: str = "") -> Any:
    return store.types["std_msgs/msg/Header"](stamp=_time(store, ns), frame_id=frame)


class LegacyBagWriter:
    """BagWriter's interface over rosbags' MCAP writer, as the lab wrote bags before CRCs."""

    def __init__(self, path: Path | str, compress: bool = True) -> None:
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        assert isinstance(self._writer.storage, McapWriter)
        self._storage = self._writer.storage

    @property
    def file(self) -> Path:
        return self._storage.path

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> Connection:
        msgdef, rihs01 = message_definition(msgtype)
        return self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                           offered_qos_profiles=list(qos))

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        self._writer.write(connection, timestamp, data)

    @property
    def message_count(self) -> int:
        return sum(self._writer.counts.values())

    def flush(self) -> None:
        if self._storage.chunk.msgs:
            self._storage.close_chunk()
        self._storage.bio.flush()

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> LegacyBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_learners(algorithm: str, robots: int, seed: int = 3) -> list[Any]:
    rng = [np.random.default_rng([seed, i]) for i in range(robots)]
    if algorithm == "pso":
        params = pso.PsoParams(particles=2 * robots, iterations=2)
        return [PsoAgent(i, robots, params, "cc", rng[i], evaluation_steps=25,
                         final_evaluations=1) for i in range(robots)]
    if algorithm == "pso-cd":
        params = pso.PsoParams(particles=2 * robots, iterations=2)
        return [PsoAgent(i, robots, params, "cd", rng[i], evaluation_steps=25,
                         final_evaluations=1) for i in range(robots)]
    return [q_agent("qlearn-table", qtable.QTableParams(), rng[i], episodes=4, episode_steps=25)
            for i in range(robots)]


def write_bag(path: Path, algorithm: str = "pso", robots: int = 2, seed: int = 3,
              flush_every: int = 0, on_flush: Callable[[Any, int], None] | None = None,
              tamper: float = 0.0, poses: bool = False, legacy: bool = False,
              compress: bool = True, foreign: dict[str, bytes] | None = None,
              drop: range = range(0)) -> dict[str, Any]:
    """Write the bag; returns what went in (steps, evaluations per robot, the learners).

    `flush_every` steps the bag is flushed and `on_flush(bag, step)` called (e.g. to copy
    the file as a SIGKILL would leave it); `tamper` is added to the first Evaluation's fitness;
    `legacy` writes it as older lab versions did (no CRCs); `foreign` bytes are written at
    step 5 on the topics it names by key ("best0", "scan1", ...: bytes that need not decode,
    as an older recorder wrote them); the scans and commands of the steps in `drop` are left
    out (a recorder that lost them).
    """
    store = lab_typestore()
    t = store.types
    learners = make_learners(algorithm, robots, seed)
    name = "qlearn-table" if algorithm.startswith("qlearn") else "pso"
    control = "cd" if algorithm == "pso-cd" else "cc"
    world = np.random.default_rng(seed + 100)
    evaluations = [0] * robots
    writer = LegacyBagWriter(path, compress) if legacy else BagWriter(path, compress=compress)
    with writer as bag:
        conns = {"info": bag.add_topic("/run/info", "swarm_msgs/msg/RunInfo",
                                       [offered_qos(1, True)])}
        if poses:
            conns["poses"] = bag.add_topic("/world/poses", "geometry_msgs/msg/PoseArray")
        for i in range(robots):
            conns[f"scan{i}"] = bag.add_topic(f"/robot_{i}/proximity",
                                              "swarm_msgs/msg/ProximityScan")
            conns[f"wheels{i}"] = bag.add_topic(f"/robot_{i}/wheels",
                                                "swarm_msgs/msg/WheelSpeeds")
            conns[f"eval{i}"] = bag.add_topic(f"/robot_{i}/evaluation",
                                              "swarm_msgs/msg/Evaluation")
        for j in range(2 * robots if name == "pso" else 0):
            conns[f"best{j}"] = bag.add_topic(f"/pso/particle_{j}/best",
                                              "swarm_msgs/msg/ParticleBest")
        config = (f"world: {{control_period: 0.032, arena_size: 1.0}}\n"
                  f"agent: {{control: {control}, evaluation_steps: 25}}\n")
        info = t["swarm_msgs/msg/RunInfo"](
            header=_header(store, 0), run_id="synthetic", seed=seed, algorithm=name,
            robots=robots, config_yaml=config, git_commit="none", versions_yaml="")
        bag.write(conns["info"], 0, store.serialize_cdr(info, "swarm_msgs/msg/RunInfo"))
        if flush_every:
            bag.flush()  # as the recorder does: the run's info is safe on disk at once
        step = 0
        while not all(learner.done for learner in learners):
            ns = step * PERIOD_NS
            if step == 5:
                for key, data in (foreign or {}).items():
                    bag.write(conns[key], ns, data)
            for i, learner in enumerate(learners):
                scan = world.random(9).astype(np.float32) ** 3  # mostly far, sometimes near
                msg = t["swarm_msgs/msg/ProximityScan"](
                    header=_header(store, ns, f"robot_{i}"), robot=i, step=step,
                    proximity=scan)
                if step not in drop:
                    bag.write(conns[f"scan{i}"], ns,
                              store.serialize_cdr(msg, "swarm_msgs/msg/ProximityScan"))
                out = learner.on_scan(step, scan.astype(np.float64))
                for r in out.finished:
                    fitness = r.fitness + (tamper if sum(evaluations) == 0 else 0.0)
                    ev = t["swarm_msgs/msg/Evaluation"](
                        header=_header(store, ns, f"robot_{i}"), robot=i, algorithm=name,
                        kind=r.kind, evaluation=r.evaluation, iteration=r.iteration,
                        particle=r.particle, fitness=fitness, f_v=r.f_v, f_i=r.f_i,
                        steps=r.steps, first_step=r.start_step, last_step=r.end_step,
                        start=_time(store, r.start_step * PERIOD_NS),
                        end=_time(store, r.end_step * PERIOD_NS),
                        position=np.asarray(r.position, dtype=np.float64))
                    bag.write(conns[f"eval{i}"], ns,
                              store.serialize_cdr(ev, "swarm_msgs/msg/Evaluation"))
                    evaluations[i] += 1
                for b in out.share:
                    best = t["swarm_msgs/msg/ParticleBest"](
                        header=_header(store, ns), particle=b.particle, iteration=b.iteration,
                        position=np.asarray(b.position, dtype=np.float64), fitness=b.fitness,
                        evaluations=b.evaluations)
                    bag.write(conns[f"best{b.particle}"], ns,
                              store.serialize_cdr(best, "swarm_msgs/msg/ParticleBest"))
                cmd = t["swarm_msgs/msg/WheelSpeeds"](
                    header=_header(store, ns, f"robot_{i}"), robot=i, step=step,
                    left=out.left, right=out.right, evaluation=out.evaluation)
                if step not in drop:
                    bag.write(conns[f"wheels{i}"], ns,
                              store.serialize_cdr(cmd, "swarm_msgs/msg/WheelSpeeds"))
            if poses:
                bag.write(conns["poses"], ns, store.serialize_cdr(
                    _poses(store, ns, step, robots), "geometry_msgs/msg/PoseArray"))
            step += 1
            if flush_every and step % flush_every == 0:
                bag.flush()
                if on_flush is not None:
                    on_flush(bag, step)
    return {"steps": step, "evaluations": evaluations, "learners": learners}


def _poses(store: Any, ns: int, step: int, robots: int) -> Any:
    """Robots on circles in the arena, one lap per 200 steps."""
    t = store.types
    out = []
    for i in range(robots):
        angle = 2 * math.pi * (step / 200 + i / robots)
        heading = angle + math.pi / 2
        out.append(t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.3 * math.cos(angle),
                                                  y=0.3 * math.sin(angle), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))))
    return t["geometry_msgs/msg/PoseArray"](header=_header(store, ns, "arena"), poses=out)
