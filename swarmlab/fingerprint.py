"""The parts of one run agree on their settings: the run's fingerprint, on a latched topic.

A run split over hosts (`--part world`, `--part agents`) is started by hand on each host, so
two parts may be given different settings (another `--robots`, seed, learner setting, or
another version of the lab). The world part (and a whole run) publishes its fingerprint on
`/run/fingerprint` (std_msgs/String, JSON; reliable, transient local, so a part that comes
later still gets it); an agents part waits for it before it starts any agent (bounded by
`startup_timeout`) and refuses, with one line naming what differs, a run that is not its own.
It also refuses to start an agent for a robot that a live agent already drives (the case of
overlapping `--robot-ids`): nothing of the part is started then.

What must agree is what decides the numbers: the world model, the seed, the clock, the start
poses, what happens to a lost robot, the agents' learner and its settings, the evaluations
expected, and the lab's version. Tolerances (timeouts, pacing, publishing rates) and the part's
own settings (checkpoint folder, exit when done) may differ per host.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from typing import Any

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

__all__ = ["TOPIC", "differences", "fingerprint", "publish", "wait_for_world"]

TOPIC = "/run/fingerprint"
_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Settings that may differ between the parts of one run (per host, or tolerances).
_FREE = {"server": {"command_timeout", "startup_timeout", "recorder_timeout", "command_expiry",
                    "poses_every", "snapshot_rate", "step_rate", "extra_subscribers",
                    "await_recorder", "exit_when_done", "lost_after_misses", "lost_timeout",
                    "watchdog_timeout"},
         "agent": {"neighbour_timeout", "world_timeout", "exit_when_done", "checkpoint_dir",
                   "watchdog_timeout"}}


def fingerprint(config: dict[str, Any], version: str) -> dict[str, Any]:
    """What every part of the run must agree on, from the run's checked `config`."""
    out: dict[str, Any] = {"version": version}
    for section, value in config.items():
        if isinstance(value, dict):
            free = _FREE.get(section, set())
            out[section] = {k: v for k, v in value.items() if k not in free}
        else:
            out[section] = value
    return out


def _flat(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _flat(v, f"{prefix}{k}.")
    else:
        yield prefix.rstrip("."), value


def differences(mine: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """`key: world part X, this part Y` for every setting that differs (sorted)."""
    a, b = dict(_flat(mine)), dict(_flat(theirs))
    return [f"{key}: world part {b.get(key, '(none)')!r}, this part {a.get(key, '(none)')!r}"
            for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]


def publish(node: Any, fp: dict[str, Any]) -> Any:
    """Publish `fp` on TOPIC from `node` (latched); the publisher (keep it alive)."""
    pub = node.create_publisher(String, TOPIC, _QOS)
    pub.publish(String(data=json.dumps(fp, sort_keys=True, default=str)))
    return pub


def wait_for_world(node: Any, spin: Callable[[float], None], fp: dict[str, Any],
                   timeout: float, stop_asked: Callable[[], bool]) -> str:
    """Wait (at most `timeout` wall s) for the world part's fingerprint; "" if it matches,
    else the one line that refuses this part (or says that no world part came)."""
    heard: list[str] = []
    sub = node.create_subscription(String, TOPIC, lambda m: heard.append(m.data), _QOS)
    domain = node.context.get_domain_id()
    try:
        deadline = time.monotonic() + timeout
        while not heard:
            if stop_asked():
                return ""
            if time.monotonic() > deadline:
                return (f"no world part on ROS domain {domain} within startup_timeout = "
                        f"{timeout:g} s (is `./swarm run --part world --domain {domain}` "
                        f"running, with discovery that reaches this host?)")
            spin(0.1)
        try:
            theirs = json.loads(heard[-1])
        except ValueError:
            return (f"the fingerprint on {TOPIC} of ROS domain {domain} is not JSON: "
                    f"{heard[-1][:80]!r}")
        diff = differences(fp, theirs)
        if not diff:
            return ""
        shown = "; ".join(diff[:4]) + (f"; and {len(diff) - 4} more" if len(diff) > 4 else "")
        return (f"this agents part's settings differ from the world part's on ROS domain "
                f"{domain}: {shown}: start every part of a run with the same settings")
    finally:
        node.destroy_subscription(sub)
