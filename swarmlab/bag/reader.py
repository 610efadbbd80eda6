"""Reading a run's bag with rosbags alone: the definitions come from the bag, not from us.

`open_bag(PATH)` takes a bag directory, the run folder around it (`RUN_DIR` with `bag/`), or
the .mcap file, and gives a `Bag`: its topics, decoded messages in time order, the run's
`RunInfo` and configuration, and `result.json` when the run folder has one.

A damaged bag gives a `BagError` naming the file and the damage, never a reader's own
exception: the summary's CRC is checked before rosbags trusts its chunk index (a damaged
index could make it skip messages silently), and a chunk that fails its CRC while being
read is named by `swarmlab.bag.verify`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader, AnyReaderError

from sim_server.world.config import WorldConfig
from swarmlab.bag.errors import BagError, BagNotClosedError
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
    """The bag directory meant by `path` (bag dir, run dir with bag/, or the .mcap file)."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        p = p.parent
    if p.is_dir() and not (p / "metadata.yaml").exists() and (p / "bag").is_dir():
        p = p / "bag"
    if not p.is_dir():
        raise BagError(f"{path}: no such bag (expected a bag directory, a run folder with bag/ "
                       f"in it, or an .mcap file)")
    if not (p / "metadata.yaml").exists():
        if any(p.glob("*.mcap")):
            raise BagNotClosedError(
                f"{p} has an MCAP file but no metadata.yaml: its recorder did not close it "
                f"(killed?). Recover it with: ./swarm bag repair {p}")
        raise BagError(f"{p}: not a bag (no metadata.yaml, no .mcap file)")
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

    @property
    def files(self) -> list[Path]:
        return sorted(self.path.glob("*.mcap"))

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
        if integrity.verdict == DAMAGED and integrity.lines():
            return (f"cannot read {self.path}: {integrity.lines()[0]} ({what}). See ./swarm "
                    f"bag verify {self.path}; ./swarm bag repair {self.path} salvages the "
                    f"intact chunks")
        return f"cannot read {self.path}: {what}. Check it with ./swarm bag verify {self.path}"

    def messages(self, *, msgtypes: Iterable[str] = (), topics: Iterable[str] = (),
                 start_ns: int | None = None, end_ns: int | None = None
                 ) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time ns, decoded message) of the chosen topics, in time order."""
        deserialize = self.reader.typestore.deserialize_cdr
        for topic, msgtype, t, data in self.raw(msgtypes=msgtypes, topics=topics,
                                                 start_ns=start_ns, end_ns=end_ns):
            try:
                message = deserialize(data, msgtype)
            except Exception as exc:  # a payload that is not the CDR of its type
                raise BagError(f"{self.path}: the {msgtype} message on {topic} at t = "
                               f"{t * 1e-9:.3f} s does not decode ({type(exc).__name__}: "
                               f"{exc}); the bag may be damaged: ./swarm bag verify "
                               f"{self.path}") from None
            yield topic, t, message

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


@contextmanager
def open_bag(path: Path | str) -> Iterator[Bag]:
    """Open a bag for reading with rosbags' AnyReader (types from the bag's definitions)."""
    bag_dir = resolve_bag(path)
    for file in sorted(bag_dir.glob("*.mcap")):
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
        reader = AnyReader([bag_dir])
        reader.open()
    except Exception as exc:  # AnyReaderError, or what a damaged file makes rosbags raise
        what = " ".join(str(exc).split()) if isinstance(exc, AnyReaderError) else \
            f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        raise BagError(f"cannot open the bag {bag_dir}: {what}. Check it with ./swarm bag "
                       f"verify {bag_dir}") from None
    try:
        yield Bag(bag_dir, reader)
    finally:
        reader.close()
