"""How the lab finds learners: the Python entry-point group ``swarmlab.learners``, each entry
point naming a `LearnerSpec`.

Part of the learner API; import it from `robot_agent.core.learner`.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from importlib.metadata import entry_points

from swarm_common.config import ConfigError

from ._spec import LearnerSpec

__all__ = ["ENTRY_POINT_GROUP", "broken_learners", "learner", "learners"]

ENTRY_POINT_GROUP = "swarmlab.learners"


@cache
def _load() -> tuple[dict[str, LearnerSpec], dict[str, str]]:
    found: dict[str, LearnerSpec] = {}
    broken: dict[str, str] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            spec = ep.load()
        except Exception as exc:  # a broken plug-in must not take the lab down
            broken[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}".splitlines()[0]
            continue
        if not isinstance(spec, LearnerSpec):
            broken[ep.name] = f"{ep.value} is a {type(spec).__name__}, not a LearnerSpec"
        elif spec.name != ep.name:
            broken[ep.name] = f"{ep.value} is named {spec.name!r}, not {ep.name!r}"
        elif not dataclasses.is_dataclass(spec.settings):
            broken[ep.name] = f"{ep.value}: its settings {spec.settings!r} are not a dataclass"
        elif ep.name not in found:
            found[ep.name] = spec
    return found, broken


def learners() -> dict[str, LearnerSpec]:
    """The installed learners by name (entry-point group ``swarmlab.learners``)."""
    return dict(_load()[0])


def broken_learners() -> dict[str, str]:
    """Entry points that do not load as a learner: name -> why (one line)."""
    return dict(_load()[1])


def learner(name: str) -> LearnerSpec:
    """The installed learner `name`; ConfigError naming the installed ones otherwise."""
    found, broken = _load()
    if name in found:
        return found[name]
    if name in broken:
        raise ConfigError(f"algorithm = {name!r}: its plug-in does not load ({broken[name]})")
    names = ", ".join(found) or "none (run ./swarm setup)"
    raise ConfigError(f"algorithm = {name!r}: expected an installed learner: {names}")
