"""Reading a run's bag with rosbags alone: the definitions come from the bag, not from us.

`open_bag(PATH)` takes a bag directory, the run folder around it (`RUN_DIR` with `bag/`), or
the .mcap file, and gives a `Bag`: its topics, decoded messages in time order, the run's
`RunInfo` and configuration, and `result.json` when the run folder has one.

Bags the lab did not write read too, as far as rosbags reads them (`swarmlab.bag.formats`):
a rosbag2 directory of sqlite3 databases (or one of its .db3 files), MCAP files from any
writer, a ROS 1 `.bag` file. A bag without message definitions (rosbag2 before Iron, most
sqlite3 bags) is read with the standard types of ROS 2 Jazzy (ROS 1: Noetic); `Bag.lab`
tells whether the lab recorded it (it defines the lab's `swarm_msgs` types).

A damaged bag gives a `BagError` naming the file and the damage, never a reader's own
exception: the summary's CRC is checked before rosbags trusts its chunk index (a damaged
index could make it skip messages silently), and a chunk that fails its CRC while being
read is named by `swarmlab.bag.verify`.

A message whose bytes do not decode as its topic's type (a bag recorded by an older lab
version may hold foreign bytes; the recorder now keeps those out) is skipped by `messages`
and counted (`Bag.skipped`); `open_bag` tells the count in one line on stderr when the bag
is closed, so every reader (curves, export, trajectories, rescore, series) goes on with the
rest.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from sim_server.world.config import WorldConfig
from swarmlab.bag.errors import BagError, BagNotClosedError
from swarmlab.bag.formats import MCAP, ROS1, SQLITE3, STORAGE_NAMES, locate_bag, one_line
from swarmlab.bag.scan import summary_problem
from swarmlab.bag.verify import DAMAGED, file_contents, metadata_problem, verify_bag

__all__ = ["Bag", "TopicSummary", "open_bag", "resolve_bag", "stamp_ns"]

RUN_INFO = "swarm_msgs/msg/RunInfo"


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int


def resolve_bag(path: Path | str) -> Path:
    """The bag directory meant by `path` (bag dir, run dir with bag/, or the .mcap file; a
    sqlite3 rosbag2's directory or .db3 file), or the ROS 1 .bag file."""
    storage, where = locate_bag(path)
    if storage == ROS1:
        return where
    if storage == SQLITE3:
        if not (where / "metadata.yaml").exists():
            raise BagError(f"{where} has a sqlite3 database but no metadata.yaml: rosbag2 "
                           f"writes it when the recording is closed (killed?); `ros2 bag "
                           f"reindex {where}` writes it anew")
        return where
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        p = p.parent
    if p.is_dir() and not (p / "metadata.yaml").exists() and (p / "bag").is_dir():
        p = p / "bag"
    if p.is_file():
        raise BagError(f"{path}: not a bag file (expected a bag directory, a run folder with "
                       f"bag/ in it, an .mcap or .db3 file, or a ROS 1 .bag file)")
    if not p.is_dir():
        raise BagError(f"{path}: no such bag (expected a bag directory, a run folder with bag/ "
                       f"in it, an .mcap or .db3 file, or a ROS 1 .bag file)")
    if not (p / "metadata.yaml").exists():
        if any(p.glob("*.mcap")):
            raise BagNotClosedError(
                f"{p} has an MCAP file but no metadata.yaml: its recorder did not close it "
                f"(killed?). Recover it with: ./swarm bag repair {p}")
        raise BagError(f"{p}: not a bag (no metadata.yaml, no .mcap, .db3 or ROS 1 .bag file)")
    return p


def stamp_ns(t: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


class Bag:
    """An open bag (use `open_bag`)."""

    def __init__(self, path: Path, reader: AnyReader) -> None:
        self.path, self.reader = path, reader
        self._info: Any = None
        self._info_read = False
        self._skipped: dict[str, set[tuple[int, int]]] = {}  # topic -> (time, hash) skipped

    @property
    def files(self) -> list[Path]:
        if self.path.is_file():  # a ROS 1 bag
            return [self.path]
        return sorted(self.path.glob("*.mcap")) or sorted(self.path.glob("*.db3"))

    @property
    def storage(self) -> str:
        """The bag's format: mcap, sqlite3 or ros1 (`swarmlab.bag.formats`)."""
        if not self.reader.is2:
            return ROS1
        return MCAP if any(self.path.glob("*.mcap")) else SQLITE3

    @property
    def storage_name(self) -> str:
        """The format as `bag info` names it: MCAP, sqlite3, ROS 1."""
        return STORAGE_NAMES[self.storage]

    @property
    def lab(self) -> bool:
        """Whether the lab recorded the bag: it defines the lab's swarm_msgs types."""
        return any(c.msgtype.startswith("swarm_msgs/") for c in self.reader.connections)

    @property
    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    @property
    def duration_s(self) -> float:
        """Last minus first log time (the bag's time axis is simulated time)."""
        if not self.reader.message_count:
            return 0.0
        return (self.reader.end_time - 1 - self.reader.start_time) * 1e-9

    @property
    def message_count(self) -> int:
        return int(self.reader.message_count)

    def topics(self) -> list[TopicSummary]:
        return [TopicSummary(c.topic, c.msgtype, c.msgcount) for c in self.reader.connections]

    def has(self, msgtype: str) -> bool:
        return any(c.msgtype == msgtype and c.msgcount for c in self.reader.connections)

    def raw(self, *, msgtypes: Iterable[str] = (), topics: Iterable[str] = (),
            start_ns: int | None = None, end_ns: int | None = None
            ) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log time ns, CDR bytes) of the chosen topics, in time order.
        BagError naming the damaged chunk if one of them cannot be read."""
        types, names = set(msgtypes), set(topics)
        conns = [c for c in self.reader.connections
                 if c.msgtype in types or c.topic in names]
        if not conns:
            return
        messages = self.reader.messages(conns, start=start_ns, stop=end_ns)
        while True:
            try:
                conn, t, data = next(messages)
            except StopIteration:
                return
            except Exception as exc:  # rosbags' ReaderError, or a codec's, on a damaged chunk
                raise BagError(self.damage(exc)) from None
            yield conn.topic, conn.msgtype, t, data

    def damage(self, exc: BaseException) -> str:
        """One line on why reading failed: the first damaged chunk, as verify finds it."""
        integrity = verify_bag(self.path)
        what = " ".join(f"{type(exc).__name__}: {exc}".split())
        if integrity.verdict == DAMAGED and integrity.lines() and integrity.storage != MCAP:
            return (f"cannot read {self.path}: {integrity.lines()[0].rstrip('.')}. See ./swarm "
                    f"bag verify {self.path}")
        if integrity.verdict == DAMAGED and integrity.lines():
            return (f"cannot read {self.path}: {integrity.lines()[0]} ({what}). See ./swarm "
                    f"bag verify {self.path}; ./swarm bag repair {self.path} salvages the "
                    f"intact chunks")
        return f"cannot read {self.path}: {what}. Check it with ./swarm bag verify {self.path}"

    def messages(self, *, msgtypes: Iterable[str] = (), topics: Iterable[str] = (),
                 start_ns: int | None = None, end_ns: int | None = None
                 ) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time ns, decoded message) of the chosen topics, in time order."""
        store = self.reader.typestore
        deserialize = store.deserialize_cdr if self.reader.is2 else store.deserialize_ros1
        for topic, msgtype, t, data in self.raw(msgtypes=msgtypes, topics=topics,
                                                 start_ns=start_ns, end_ns=end_ns):
            try:
                message = deserialize(data, msgtype)
            except Exception:  # a payload that is not the CDR of its type: skipped, counted
                self._skipped.setdefault(topic, set()).add((t, hash(bytes(data))))
                continue
            yield topic, t, message

    @property
    def skipped(self) -> dict[str, int]:
        """Messages skipped so far because they do not decode as their type, per topic."""
        return {topic: len(seen) for topic, seen in sorted(self._skipped.items())}

    def skipped_line(self) -> str:
        """One line on the messages skipped ('' if none)."""
        counts = self.skipped
        total = sum(counts.values())
        if not total:
            return ""
        per = ", ".join(f"{topic} {n}" for topic, n in counts.items())
        return (f"{self.path}: skipped {total} message{'s' * (total != 1)} that do"
                f"{'es' * (total == 1)} not decode as their topic's type ({per}); see "
                f"./swarm bag verify {self.path}")

    @property
    def run_info(self) -> Any:
        """The bag's RunInfo message (None if it has none)."""
        if not self._info_read:
            self._info_read = True
            self._info = next((m for _, _, m in self.messages(msgtypes=[RUN_INFO])), None)
        return self._info

    @property
    def config(self) -> dict[str, Any]:
        """The run's configuration (RunInfo.config_yaml), {} if unknown."""
        info = self.run_info
        if info is None or not info.config_yaml:
            return {}
        try:
            loaded = yaml.safe_load(info.config_yaml)
        except yaml.YAMLError:
            return {}
        return loaded if isinstance(loaded, dict) else {}

    def setting(self, section: str, key: str, default: Any) -> Any:
        """config[section][key] of the run, or `default`."""
        value = self.config.get(section, {})
        return value.get(key, default) if isinstance(value, dict) else default

    def learner_settings(self, spec: Any) -> Any:
        """The run's learner settings (a `LearnerSpec.settings`) from its configuration: the
        `learner` section, and the keys of the learner that older lab versions kept under
        `agent` (control, final_evaluations, episodes). ConfigError if they do not fit."""
        names = set(spec.setting_names())
        agent, own = self.config.get("agent", {}), self.config.get("learner", {})
        values = {k: v for k, v in (agent if isinstance(agent, dict) else {}).items()
                  if k in names and not (k == "episodes" and v == 0)}
        values.update(own if isinstance(own, dict) else {})
        return spec.settings_from({k: v for k, v in values.items() if k in names})

    @property
    def control_period(self) -> float:
        """The world's control period in seconds, from the run's recorded configuration (the
        world's default when the bag does not say)."""
        value = self.setting("world", "control_period", None)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
            return float(value)
        return WorldConfig().control_period

    @property
    def result(self) -> dict[str, Any] | None:
        """The run folder's result.json (next to the bag), if there is one."""
        for candidate in (self.path.parent / "result.json", self.path / "result.json"):
            if candidate.exists():
                try:
                    loaded = json.loads(candidate.read_text())
                except (OSError, ValueError):
                    return None
                return loaded if isinstance(loaded, dict) else None
        return None


def _default_typestore(ros1: bool) -> Any:
    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)


def _open_reader(bag: Path) -> AnyReader:
    """rosbags' AnyReader on `bag`, open: with the types the bag defines; one that defines
    none (rosbag2 before Iron, a sqlite3 bag of rosbag2's own writer) with the standard
    types of ROS 2 Jazzy (ROS 1: Noetic), and a bag that defines only some of its types gets
    the standard ones of the rest."""
    reader = AnyReader([bag])
    try:
        reader.open()
    except AnyReaderError as exc:
        if "no type definitions" not in str(exc):
            raise
        reader = AnyReader([bag], default_typestore=_default_typestore(bag.suffix == ".bag"))
        reader.open()
        return reader
    store = reader.typestore
    if any(c.msgtype not in store.fielddefs for c in reader.connections):
        default = _default_typestore(not reader.is2)
        store.register({name: definition for name, definition in default.fielddefs.items()
                        if name not in store.fielddefs})
    return reader


@contextmanager
def open_bag(path: Path | str, report_skipped: bool = True) -> Iterator[Bag]:
    """Open a bag for reading with rosbags' AnyReader (types from the bag's definitions).
    With `report_skipped`, the messages skipped as undecodable are told in one line on
    stderr when it closes."""
    bag_dir = resolve_bag(path)
    for file in sorted(bag_dir.glob("*.mcap")) if bag_dir.is_dir() else []:
        try:
            problem, scan = summary_problem(file)
        except OSError as exc:
            raise BagError(f"cannot read {file}: {exc}") from None
        meta = None if problem else metadata_problem(bag_dir, file, file_contents(scan, True))
        if problem or meta:
            what = problem or (meta.text() if meta else "")
            raise BagError(f"cannot open the bag {bag_dir}: {file.name}: {what}. See "
                           f"./swarm bag verify {bag_dir}; ./swarm bag repair {bag_dir} "
                           f"salvages the intact chunks")
    try:
        reader = _open_reader(bag_dir)
    except Exception as exc:  # AnyReaderError, or what a damaged file makes rosbags raise
        what = one_line(exc) if isinstance(exc, AnyReaderError) else \
            f"{type(exc).__name__}: {one_line(exc)}"
        what = what.rstrip(".")
        raise BagError(f"cannot open the bag {bag_dir}: {what}. Check it with ./swarm bag "
                       f"verify {bag_dir}") from None
    bag = Bag(bag_dir, reader)
    try:
        yield bag
    finally:
        reader.close()
        line = bag.skipped_line()
        if report_skipped and line:
            print(line, file=sys.stderr, flush=True)
