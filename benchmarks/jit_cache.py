"""The shared numba cache (`swarm_common.jitcache`, `SWARM_JIT_CACHE`) across checkouts.

    ./swarm bench jit_cache

Runs the same short job three times, each in a fresh interpreter, with an empty cache folder
of its own: (a) cold, in this checkout; (b) again in this checkout (numba loads what (a)
wrote); (c) in a copy of this checkout's sources at another path (a fresh clone's case: other
paths, other modification times). Prints the wall time of each and (b) / (a), (c) / (a). The
job compiles what the test suite and every run compile: the agents' controller, the batch
engine, and one tiny row of each of the paper's three learners on it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from swarmlab import toolchain
from swarmlab.jitwarm import JOBS

# The controller and the batch rows, as before `swarmlab.jitwarm` existed (its first job).
JOB = ("from robot_agent.core.controller import warm_up\nwarm_up()\n"
       + JOBS["batch engine and its learners"])
SOURCES = ("swarm_common", "swarm_ros", "sim_server", "robot_agent", "swarm_batch", "swarmlab",
           "requirements", "pyproject.toml")


def _run(checkout: Path, cache: Path) -> float:
    env = toolchain.environment()
    env["SWARM_JIT_CACHE"] = str(cache)
    env["PYTHONPATH"] = os.pathsep.join([str(checkout), *env["PYTHONPATH"].split(os.pathsep)[1:]])
    python = str(toolchain.venv_dir() / "bin" / "python")
    start = time.perf_counter()
    subprocess.run([python, "-c", JOB], cwd=checkout, env=env, check=True, timeout=900,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="swarm-jit-bench-") as tmp:
        cache = Path(tmp) / "cache"
        copy = Path(tmp) / "elsewhere"
        copy.mkdir()
        for name in SOURCES:
            source = toolchain.ROOT / name
            if source.is_dir():
                shutil.copytree(source, copy / name,
                                ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            else:
                shutil.copy2(source, copy / name)
        cold = _run(toolchain.ROOT, cache)
        warm = _run(toolchain.ROOT, cache)
        other = _run(copy, cache)
    print(f"cold (empty cache):              {cold:6.1f} s")
    print(f"warm, same checkout:             {warm:6.1f} s  ratio {warm / cold:.2f}")
    print(f"warm, another checkout (a clone): {other:6.1f} s  ratio {other / cold:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
