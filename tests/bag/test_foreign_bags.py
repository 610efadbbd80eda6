"""The bag tools on bags the lab did not write: rosbags' own writers, standard messages.

Three bags with the same content (std_msgs/String, sensor_msgs/Imu, geometry_msgs/
PoseStamped, stamped with wall-clock time) are written with rosbags alone, as another
lab would: a sqlite3 rosbag2 and an MCAP rosbag2 (`rosbags.rosbag2.Writer`, ROS 2 Jazzy
types; its MCAP writer stores no CRCs) and a ROS 1 bag (`rosbags.rosbag1.Writer`, Noetic
types). The real CLI runs on them as subprocesses, as a user runs it: info, verify and
export do their work; curves and trajectories say in one line what is missing (exit 1);
no output holds a traceback, a `None` or an empty quote.
"""

from __future__ import annotations

import csv
import json
import re
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[2]
KINDS = ["sqlite3", "mcap", "ros1"]
START_NS = 1_700_000_000 * 10**9  # 2023-11-14 22:13:20 UTC
# topic -> (type, messages, period ns)
TOPICS = {"/chatter": ("std_msgs/msg/String", 5, 100_000_000),
          "/imu": ("sensor_msgs/msg/Imu", 7, 50_000_000),
          "/robot/pose": ("geometry_msgs/msg/PoseStamped", 3, 300_000_000)}
CSV_NAMES = {"/chatter": "chatter.csv", "/imu": "imu.csv", "/robot/pose": "robot.pose.csv"}
FORMATS = {"sqlite3": "sqlite3", "mcap": "MCAP", "ros1": "ROS 1"}  # as `bag info` names them


def _message(store: Any, topic: str, k: int, ns: int) -> Any:
    t = store.types
    fields = t["std_msgs/msg/Header"].__dataclass_fields__
    seq = {"seq": k} if "seq" in fields else {}  # ROS 1's Header has one
    header = t["std_msgs/msg/Header"](**seq, stamp=t["builtin_interfaces/msg/Time"](
        sec=ns // 10**9, nanosec=ns % 10**9), frame_id="map")
    quaternion = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    if topic == "/chatter":
        return t["std_msgs/msg/String"](data=f"hello {k}")
    if topic == "/imu":
        vector = t["geometry_msgs/msg/Vector3"]
        return t["sensor_msgs/msg/Imu"](
            header=header, orientation=quaternion, orientation_covariance=np.zeros(9),
            angular_velocity=vector(x=0.0, y=0.0, z=0.1 * k),
            angular_velocity_covariance=np.full(9, 0.01),
            linear_acceleration=vector(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9))
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(k), y=0.5, z=0.0), orientation=quaternion)
    return t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)


def write_foreign(path: Path, kind: str, messages: bool = True) -> Path:
    """A bag of `kind` (sqlite3, mcap, ros1) at `path` (ROS 1: `path`.bag) with TOPICS."""
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        path = path.with_suffix(".bag")
        writer: Any = Ros1Writer(path)
    else:
        writer = Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3
                            if kind == "sqlite3" else StoragePlugin.MCAP)
    with writer:
        for topic, (msgtype, count, period) in TOPICS.items():
            conn = writer.add_connection(topic, msgtype, typestore=store)
            for k in range(count if messages else 0):
                ns = START_NS + k * period
                writer.write(conn, ns, serialize(_message(store, topic, k, ns), msgtype))
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("foreign")
    return {kind: write_foreign(root / kind, kind) for kind in KINDS}


def run(*args: str, swarm: bool = False) -> tuple[int, str, str]:
    """`python -m swarmlab bag ARGS` (what ./swarm runs; `swarm`) or its bag commands alone
    (`python -m swarmlab.bag.cli`: the same code, a third of the start-up time)."""
    entry = ["-m", "swarmlab", "bag"] if swarm else ["-m", "swarmlab.bag.cli"]
    out = subprocess.run([sys.executable, *entry, *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    for text in (out.stdout, out.stderr):
        assert "Traceback" not in text and "None" not in text and "''" not in text, text
    return out.returncode, out.stdout, out.stderr


@pytest.mark.parametrize("kind", KINDS)
def test_info_tells_topics_types_counts_and_that_it_is_no_lab_run(bags: dict[str, Path],
                                                                 kind: str) -> None:
    code, out, err = run("info", str(bags[kind]), swarm=True)
    assert code == 0, err
    for topic, (msgtype, count, _) in TOPICS.items():
        assert re.search(rf"^  {re.escape(topic)}\s+{re.escape(msgtype)}\s+{count}$", out,
                         re.MULTILINE), out
    assert f"{sum(n for _, n, _ in TOPICS.values())} messages" in out
    assert f" MB, {FORMATS[kind]})" in out
    assert "run:         not a lab run: no /run/info" in out
    assert "0.60 s (log time 1700000000.000 - 1700000000.600 s, 2023-11-14 22:13:20.000" in out
    assert "record:      every message decodes" in out
    assert "older lab version" not in out and "did not finish" not in out
    code, out, _ = run("info", str(bags[kind]), "--json")
    summary = json.loads(out)
    assert code == 0 and summary["lab"] is False
    assert {t: (m, n) for t, m, n in summary["topics"]} == {
        t: (m, n) for t, (m, n, _) in TOPICS.items()}


CHECKS = {
    "sqlite3": ["sqlite3 rosbag2, a format without CRCs, checked as far as it allows",
                "SQLite integrity check ok", "metadata.yaml agrees with the databases "
                "(3 topics, 15 messages"],
    "mcap": ["not verifiable by CRC: written by rosbags-", "structure and index checks only; "
             "they pass", "1 chunk and 15 messages are well-formed", "metadata.yaml agrees"],
    "ros1": ["ROS 1 bag, a format without CRCs, checked as far as it allows",
             "index parse", "1 chunk decompresses", "15 messages of 3 topics"],
}


@pytest.mark.parametrize("kind", KINDS)
def test_verify_names_the_checks_the_format_allows(bags: dict[str, Path], kind: str) -> None:
    code, out, err = run("verify", str(bags[kind]))
    assert code == 0 and err == "", err
    assert len(out.strip().splitlines()) == 1, out
    for phrase in CHECKS[kind]:
        assert phrase in out, out
    assert "older lab version" not in out


@pytest.mark.parametrize("kind", KINDS)
def test_export_writes_one_csv_per_topic(bags: dict[str, Path], kind: str,
                                         tmp_path: Path) -> None:
    out_dir = tmp_path / "csv"
    code, out, err = run("export", str(bags[kind]), "--csv", str(out_dir))
    assert code == 0, err
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(CSV_NAMES.values())
    tables = {}
    for topic, name in CSV_NAMES.items():
        with (out_dir / name).open(newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == TOPICS[topic][1]
        assert f"{out_dir / name}: {len(rows)} rows" in out
        tables[topic] = rows
    assert [r["data"] for r in tables["/chatter"]] == [f"hello {k}" for k in range(5)]
    assert tables["/chatter"][1]["time_s"] == "1700000000.100000000"
    imu = tables["/imu"][3]
    assert float(imu["angular_velocity.z"]) == pytest.approx(0.3)
    assert imu["angular_velocity_covariance.8"] == "0.01" and imu["header.frame_id"] == "map"
    assert [float(r["pose.position.x"]) for r in tables["/robot/pose"]] == [0.0, 1.0, 2.0]
    assert tables["/robot/pose"][2]["header.stamp.nanosec"] == "600000000"
    assert ("header.seq" in imu) == (kind == "ros1")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", ["curves", "trajectories"])
def test_lab_plots_say_what_is_missing(bags: dict[str, Path], kind: str, command: str,
                                       tmp_path: Path) -> None:
    png = tmp_path / "plot.png"
    code, out, err = run(command, str(bags[kind]), "-o", str(png))
    assert code == 1 and out == "", err
    assert len(err.strip().splitlines()) == 1, err
    assert str(bags[kind]) in err and "not a lab run (no /run/info" in err
    assert ("/world/poses" if command == "trajectories" else "Evaluation") in err
    assert not png.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_a_bag_without_messages(kind: str, tmp_path: Path) -> None:
    """Topics but no messages: info says so; export has nothing to do (exit 1, one line,
    no folder)."""
    bag = write_foreign(tmp_path / "empty", kind, messages=False)
    code, out, err = run("info", str(bag))
    assert code == 0, err
    assert "duration:    none: the bag holds no messages" in out
    out_dir = tmp_path / "csv"
    code, out, err = run("export", str(bag), "--csv", str(out_dir))
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert f"{bag}: nothing to export: it holds no messages" in err
    assert not out_dir.exists()
    code, out, err = run("verify", str(bag))
    assert code == 0, out + err


def test_a_sqlite3_bag_without_definitions(bags: dict[str, Path], tmp_path: Path) -> None:
    """A sqlite3 bag as rosbag2 wrote them before Iron (no message definitions): read with
    ROS 2 Jazzy's standard types; a type that is not one of them is named, not exported."""
    bag = tmp_path / "humble"
    bag.mkdir()
    (bag / "metadata.yaml").write_text((bags["sqlite3"] / "metadata.yaml").read_text()
                                       .replace("sqlite3.db3", "humble.db3")
                                       .replace("type: std_msgs/msg/String",
                                                "type: my_msgs/msg/Chat"))
    (bag / "humble.db3").write_bytes((bags["sqlite3"] / "sqlite3.db3").read_bytes())
    with sqlite3.connect(bag / "humble.db3") as db:
        db.execute("DROP TABLE message_definitions")
        db.execute("UPDATE schema SET schema_version = 3")
        db.execute("UPDATE topics SET type = 'my_msgs/msg/Chat' WHERE name = '/chatter'")
    db.close()
    code, out, err = run("info", str(bag))
    assert code == 0, err
    assert re.search(r"^  /imu\s+sensor_msgs/msg/Imu\s+7$", out, re.MULTILINE), out
    assert "record:      5 messages of types the bag does not define, nor ROS's standard " \
           "ones (/chatter my_msgs/msg/Chat 5): not decoded" in out
    code, out, err = run("export", str(bag), "--csv", str(tmp_path / "csv"))
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "csv").iterdir()) == ["imu.csv",
                                                                    "robot.pose.csv"]
    assert "not exported: /chatter: the bag does not define its type my_msgs/msg/Chat" in err


def test_damaged_foreign_bags(bags: dict[str, Path], tmp_path: Path) -> None:
    """What the checks of a format without CRCs can see: metadata.yaml that disagrees with
    the database, a ROS 1 bag cut off before its index (exit 1, the problem named)."""
    sqlite = tmp_path / "sqlite3"
    sqlite.mkdir()
    (sqlite / "sqlite3.db3").write_bytes((bags["sqlite3"] / "sqlite3.db3").read_bytes())
    (sqlite / "metadata.yaml").write_text((bags["sqlite3"] / "metadata.yaml").read_text()
                                          .replace("message_count: 7", "message_count: 8"))
    code, out, err = run("verify", str(sqlite))
    assert code == 1, err
    assert "damaged (1 problem; a sqlite3 rosbag2)" in out
    assert "metadata.yaml: disagrees with the databases: topics, types or counts differ for " \
           "/imu" in out
    code, out, err = run("info", str(sqlite))
    assert code == 1 and "integrity:   damaged: metadata.yaml" in out, err
    data = bags["ros1"].read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) * 2 // 3])
    code, out, err = run("verify", str(cut))
    assert code == 1, err
    assert "before its index" in out and "it was cut off" in out
    code, out, err = run("info", str(cut))
    assert code == 1 and "integrity:   damaged:" in out and "not read:" in out, err
    code, out, err = run("repair", str(cut))
    assert code == 2 and "rebuilds MCAP bags only" in err


def test_not_bags(tmp_path: Path) -> None:
    """A ROS 1 bag is found by its name; anything else is named for what it is."""
    text = tmp_path / "notes.bag"
    text.write_text("not a bag\n")
    code, _, err = run("verify", str(text))
    assert code == 2 and f"{text}: unreadable: not a ROS 1 bag" in err
    missing = tmp_path / "missing.bag"
    code, _, err = run("info", str(missing))
    assert code == 2 and f"{missing}: no such bag" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run("export", str(empty), "--csv", str(tmp_path / "csv"))
    assert code == 2 and "not a bag (no metadata.yaml, no .mcap, .db3 or ROS 1 .bag file)" in err
