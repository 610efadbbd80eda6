"""`./swarm topics`: what is on a ROS domain (ROS 2's own `ros2 topic list` is not on PyPI)."""

from __future__ import annotations

import argparse
import os
import time

import rclpy
from rclpy.context import Context

__all__ = ["list_topics", "topics_on_domain"]


def topics_on_domain(domain: int | None, wait: float) -> list[tuple[str, list[str], int, int]]:
    """(topic, types, publishers, subscribers) seen on `domain` after `wait` s of discovery."""
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("swarm_topics", context=context)
    try:
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            time.sleep(0.05)  # discovery runs in DDS's own threads; nothing to spin here
        out = []
        for name, types in sorted(node.get_topic_names_and_types()):
            pubs = len(node.get_publishers_info_by_topic(name))
            subs = len(node.get_subscriptions_info_by_topic(name))
            out.append((name, types, pubs, subs))
        return out
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def list_topics(args: argparse.Namespace) -> int:
    domain = args.domain if args.domain is not None else os.environ.get("ROS_DOMAIN_ID")
    rows = topics_on_domain(None if domain is None else int(domain), args.wait)
    print(f"ROS_DOMAIN_ID {domain if domain is not None else 0}: {len(rows)} topics")
    for name, types, pubs, subs in rows:
        print(f"  {name:32s} {', '.join(types):40s} {pubs} pub, {subs} sub")
    return 0
