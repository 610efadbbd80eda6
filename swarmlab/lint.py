"""`./swarm lint`: the static checks, ruff and mypy (configuration in pyproject.toml).

A step of its own in `.ci/run`, before the test suite rather than inside it: mypy alone
takes a minute or more from cold, and a lint failure is found in a minute, not after the
whole suite.
"""

from __future__ import annotations

import subprocess
import sys

from swarm_common.layout import LAYERS
from swarmlab import toolchain

__all__ = ["PACKAGES", "lint"]

# What mypy checks (typed code); ruff checks these and the tests and examples too.
PACKAGES = [*LAYERS, "benchmarks", "examples/cma_es/swarmlab_cma_es",
            "examples/gym_xnes/swarmlab_gym_xnes"]


def lint() -> int:
    """ruff, then mypy; 0 when both are clean, else 1 (their findings on stdout)."""
    failed = []
    for name, argv in (("ruff", ["ruff", "check", *PACKAGES, "tests", "examples"]),
                       ("mypy", ["mypy", *PACKAGES])):
        print(f"lint: {name}", flush=True)
        if subprocess.run([sys.executable, "-m", *argv], cwd=toolchain.ROOT).returncode:
            failed.append(name)
    if failed:
        print(f"lint: {' and '.join(failed)} found problems (above)", file=sys.stderr)
        return 1
    print("lint: clean")
    return 0
