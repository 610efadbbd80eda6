"""Whether building a learner compiles its kernels now (the default), or leaves them cold.

An agent builds its learner once, before it joins a run, and the learner warms its kernels
then (`controller.warm_up`, `fitness.warm_up`, `q_agent.warm_up`), so that its first command
does not wait for the compiler. `./swarm run` builds every robot's learner as well, before
anything starts, only to read what each will do (`total_evaluations`, `swarmlab.spec.check`):
there the warm-up is work for nothing, about 0.45 CPU s of every run's process (numba's
start-up, the SciPy import numba makes to look for BLAS, the kernels loaded from the cache).
Inside `cold()` the warm-ups return at once; a kernel is then compiled on its first call, as
numba does.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

__all__ = ["cold", "warming"]

_COLD: ContextVar[bool] = ContextVar("robot_agent_cold", default=False)


@contextmanager
def cold() -> Iterator[None]:
    """Learners built inside compile nothing until their kernels are first called."""
    token = _COLD.set(True)
    try:
        yield
    finally:
        _COLD.reset(token)


def warming() -> bool:
    """Whether a warm-up called now is to compile (False inside `cold()`)."""
    return not _COLD.get()
