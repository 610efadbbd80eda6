"""A deadline on a stage of a node process's life (start-up, shutdown) that holds even when
the process is stuck inside C code.

Seen here: a world spinning at 100 % CPU inside Fast DDS (`destroy_node` of a probe node,
`DomainParticipant::set_listener`) before it served, holding the GIL, so no Python thread
could run and no timeout of the node's own could fire. The standard library's
`faulthandler.dump_traceback_later` runs its own C thread that needs no GIL: when the
deadline passes it writes every Python thread's stack to stderr (the process's log) and ends
the process with exit code 1. `./swarm run` reports such a death with the stage and the
function it was stuck in (`swarmlab.output.death_cause`), read from that dump. No library
offers this beyond faulthandler itself; this module only names the stage in the dump.

The stage is named by the function that arms the watchdog being on the stack: the main
thread runs each stage inside `Watchdog.stage(name)`, whose frame shows as
`watchdog_stage_<name>` in the dump.
"""

from __future__ import annotations

import faulthandler
import sys
from collections.abc import Callable
from typing import TypeVar

__all__ = ["STAGES", "STAGE_PREFIX", "Watchdog"]

STAGE_PREFIX = "watchdog_stage_"
STAGES = ("startup", "shutdown")
T = TypeVar("T")


class Watchdog:
    """Runs stages of a process under a deadline of `seconds` wall seconds each (0: none)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds

    def stage(self, name: str, body: Callable[[], T]) -> T:
        """`body()`, ended with a stack dump and exit code 1 if it takes over `seconds`."""
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}: expected one of {STAGES}")
        if not self.seconds:
            return body()
        faulthandler.dump_traceback_later(self.seconds, repeat=False, file=sys.stderr,
                                          exit=True)
        try:
            if name == "startup":
                return watchdog_stage_startup(body)
            return watchdog_stage_shutdown(body)
        finally:
            faulthandler.cancel_dump_traceback_later()


# One named function per stage, so that the stage is on the stack the dump shows.
def watchdog_stage_startup(body: Callable[[], T]) -> T:
    return body()


def watchdog_stage_shutdown(body: Callable[[], T]) -> T:
    return body()
