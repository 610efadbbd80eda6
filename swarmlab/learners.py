"""`./swarm learners`: what learners are installed (entry-point group `swarmlab.learners`),
each with its settings, their defaults and ranges, and the plug-ins that failed to load."""

from __future__ import annotations

import argparse
import os
import sys

from robot_agent.core.learner import ENTRY_POINT_GROUP, broken_learners, learner, learners
from swarm_common.config import ConfigError
from swarm_common.params import field_specs

__all__ = ["list_learners"]


def _module_of(spec_build: object) -> str:
    return getattr(spec_build, "__module__", "?")


def _batched(form: object) -> str:
    """How the leaderboard runs a learner on the batch engine (LearnerSpec.batched)."""
    if form is None:
        return "the generic driver"
    name = form if isinstance(form, str) else (
        f"{getattr(form, '__module__', '?')}:{getattr(form, '__qualname__', '?')}")
    return f"batched form {name}"


def list_learners(args: argparse.Namespace) -> int:
    try:
        return _list(args)
    except BrokenPipeError:  # e.g. | head: the reader left
        sys.stdout = open(os.devnull, "w")  # nothing more is written
        return 0


def _list(args: argparse.Namespace) -> int:
    try:
        chosen = {n: learner(n) for n in args.names} if args.names else learners()
    except ConfigError as exc:
        print(f"swarm learners: {exc}", file=sys.stderr)
        return 2
    if not chosen:
        print(f"no learners installed (entry-point group {ENTRY_POINT_GROUP}); run ./swarm setup")
        return 1
    for name, spec in chosen.items():
        print(f"{name}  ({_module_of(spec.build)})\n  {spec.summary}")
        if args.brief:
            continue
        channels = spec.channels(spec.settings())
        print(f"  curve: {spec.curve}; exchange channels: {channels or 'none'}; rescore: "
              f"{spec.scoring or 'no'}; on the batch engine: {_batched(spec.batched)}")
        print("  settings (--agent-set KEY=VALUE):")
        for f in field_specs(spec.settings):
            default = f.default if not isinstance(f.default, tuple) else list(f.default)
            bounds = f" {f.interval}" if f.interval else ""
            about = f.description.split(". ")[0]  # the first sentence
            print(f"    {f.name} = {default!r}{bounds}  {about}".rstrip())
        print()
    for name, why in broken_learners().items():
        if not args.names or name in args.names:
            print(f"{name}  (does not load: {why})")
    return 0
