"""The message definitions a bag embeds: ROS 2 Jazzy's standard types plus our `swarm_msgs`.

The .msg files are read from the checkout (`msgs/swarm_msgs/msg`) or, outside a checkout,
from the built workspace (`ros2_ws/install/share/swarm_msgs/msg`) or any `AMENT_PREFIX_PATH`
prefix. Our own types are embedded with their comments (the .msg text as written), so a
reader without our code sees the field documentation too; the type hashes (RIHS01) are the
ones rosidl computes.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from swarmlab.bag.errors import BagError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["PACKAGE", "lab_typestore", "message_definition", "msg_dir", "swarm_msg_texts"]

PACKAGE = "swarm_msgs"
_ROOT = Path(__file__).resolve().parents[2]
_SEPARATOR = "=" * 80 + "\n"


def msg_dir() -> Path:
    """The folder of our .msg files (checkout first, then installed prefixes)."""
    candidates = [_ROOT / "msgs" / PACKAGE / "msg",
                  _ROOT / "ros2_ws" / "install" / "share" / PACKAGE / "msg",
                  _ROOT / "ros2_ws" / "install" / PACKAGE / "share" / PACKAGE / "msg"]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "msg")
    for folder in candidates:
        if any(folder.glob("*.msg")):
            return folder
    raise BagError(f"no {PACKAGE} .msg files in any of {[str(c) for c in candidates]}: run "
                   f"./swarm setup, or run from the checkout")


@functools.cache
def swarm_msg_texts() -> dict[str, str]:
    """`swarm_msgs/msg/<Name>` -> the .msg text, for every message of our package."""
    return {f"{PACKAGE}/msg/{p.stem}": p.read_text()
            for p in sorted(msg_dir().glob("*.msg"))}


@functools.cache
def lab_typestore() -> Typestore:
    """ROS 2 Jazzy's standard types plus ours (cached; do not register more into it)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in swarm_msg_texts().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def message_definition(msgtype: str, store: Typestore | None = None) -> tuple[str, str]:
    """(definition text in rosbag2's concatenated ros2msg layout, RIHS01 type hash)."""
    store = store or lab_typestore()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    own = swarm_msg_texts().get(msgtype)
    if own is not None:  # our own text, with its comments, in place of the bare field list
        _, sep, deps = text.partition(_SEPARATOR)
        text = own.rstrip("\n") + "\n" + sep + deps
    return text, store.hash_rihs01(msgtype)
