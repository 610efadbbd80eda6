"""A publisher and a receiver process for the message round-trip tests.

    python -m tests.ros.msg_peers publish TYPE   publish a filled TYPE on /roundtrip at 20 Hz
    python -m tests.ros.msg_peers receive TYPE   print the first TYPE received as JSON, exit
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np


def message_class(name: str) -> Any:
    import swarm_msgs.msg

    return getattr(swarm_msgs.msg, name)


def _fill(msg: Any, seed: int) -> Any:
    """Put a distinct, non-default value in every field of `msg`, recursively."""
    for i, (field, kind) in enumerate(msg.get_fields_and_field_types().items()):
        v = seed * 31 + i + 1
        cur = getattr(msg, field)
        if hasattr(cur, "get_fields_and_field_types"):
            setattr(msg, field, _fill(cur, v))
        elif kind == "string":
            setattr(msg, field, f"{field}-{v} ünïcode: a: [1, 2]")
        elif kind == "boolean":
            setattr(msg, field, True)
        elif kind.startswith(("sequence<double", "double[")):
            setattr(msg, field, [v + 0.5 * k for k in range(20)])
        elif kind.startswith("float["):
            setattr(msg, field, np.linspace(0.0, 1.0, len(cur), dtype=np.float32) + 0.125)
        elif kind in ("float", "double"):
            setattr(msg, field, v + 0.25)
        elif kind.startswith(("int", "uint")):
            bits = int("".join(c for c in kind if c.isdigit()) or 32)
            setattr(msg, field, (v * 1009) % (2 ** (bits - 1)))
        else:
            raise TypeError(f"no filler for field {field} of type {kind}")
    return msg


def filled(name: str) -> Any:
    return _fill(message_class(name)(), 1)


def to_plain(msg: Any) -> Any:
    """A JSON-able form of a message: every field, recursively."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, np.ndarray):
        return [float(x) for x in msg]
    if isinstance(msg, (list, tuple)) or type(msg).__name__ == "array":
        return [to_plain(x) for x in msg]
    return msg


def main(argv: list[str]) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    mode, name = argv
    cls = message_class(name)
    rclpy.init()
    node = rclpy.create_node(f"roundtrip_{mode}")
    try:
        if mode == "publish":
            pub = node.create_publisher(cls, "/roundtrip", 10)
            msg = filled(name)
            node.create_timer(0.05, lambda: pub.publish(msg))
            rclpy.spin(node)
        else:
            got: list[Any] = []
            node.create_subscription(cls, "/roundtrip", got.append, 10)
            while not got:
                rclpy.spin_once(node, timeout_sec=0.1)
            print(json.dumps(to_plain(got[0])), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
