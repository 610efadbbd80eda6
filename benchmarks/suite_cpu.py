"""Where the test suite's time goes: wall and CPU seconds per test file, the test process's
own and its children's (the nodes, runs and pools it starts, once reaped).

    ./swarm bench suite_cpu            # runs the suite as ./swarm test does, then the table
    ./swarm bench suite_cpu -- tests/ros -x   # or these pytest arguments
    ./swarm bench suite_cpu --tests -- tests/ros/test_hangs.py   # a row per test

It runs pytest with this module as a plugin (`pytest_runtest_protocol` below: getrusage of
the process and of its reaped children around each test; one line per test in a file per
xdist worker under a temporary folder) and prints the files by CPU seconds, with the totals
and the part of the wall time that was neither (waits). Children that outlive their test,
and grandchildren their child did not reap, are not counted. Written by hand: pytest's
`--durations` has wall times only, and no plugin on the registry splits CPU by test.
"""

from __future__ import annotations

import argparse
import collections
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from swarmlab.cli import test_workers

_OUT = "SWARM_SUITE_CPU_DIR"


def _cpu(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: Any, nextitem: Any) -> Iterator[None]:
    folder = os.environ.get(_OUT)
    start = (time.monotonic(), _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN))
    yield
    if not folder:
        return
    wall = time.monotonic() - start[0]
    own = _cpu(resource.RUSAGE_SELF) - start[1]
    children = _cpu(resource.RUSAGE_CHILDREN) - start[2]
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(Path(folder) / f"{worker}.tsv", "a") as f:
        f.write(f"{item.nodeid}\t{wall:.3f}\t{own:.3f}\t{children:.3f}\n")


def table(folder: Path, top: int = 30, by_test: bool = False) -> str:
    """The per-file (or, `by_test`, per-test) table of the lines in `folder`."""
    sums: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0.0])
    for path in sorted(folder.glob("*.tsv")):
        for line in path.read_text().splitlines():
            nodeid, *values = line.split("\t")
            wall, own, children = map(float, values)
            row = sums[nodeid.split("::")[0]]
            row[0] += wall
            row[1] += own
            row[2] += children
            row[3] += max(0.0, wall - own - children)
    if by_test:
        sums = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0.0])
        for path in sorted(folder.glob("*.tsv")):
            for line in path.read_text().splitlines():
                nodeid, *values = line.split("\t")
                wall, own, children = map(float, values)
                sums[nodeid] = [wall, own, children, max(0.0, wall - own - children)]
    total = [sum(r[k] for r in sums.values()) for k in range(4)]
    lines = [f"{'wall s':>8} {'own CPU':>8} {'children':>8} {'waiting':>8}  file"]
    for name, row in sorted(sums.items(), key=lambda kv: -(kv[1][1] + kv[1][2]))[:top]:
        lines.append(f"{row[0]:8.1f} {row[1]:8.1f} {row[2]:8.1f} {row[3]:8.1f}  {name}")
    what = "tests" if by_test else "files"
    lines.append(f"{total[0]:8.1f} {total[1]:8.1f} {total[2]:8.1f} {total[3]:8.1f}  "
                 f"all {len(sums)} {what} (CPU {total[1] + total[2]:.0f} s)")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(prog="./swarm bench suite_cpu")
    parser.add_argument("pytest_args", nargs="*", help="pytest arguments (default: the suite "
                        "on the workers ./swarm test uses)")
    parser.add_argument("--top", type=int, default=30, help="files listed (default 30)")
    parser.add_argument("--tests", action="store_true", help="a row per test, not per file")
    parser.add_argument("--keep", metavar="DIR", help="keep the per-worker lines (one .tsv "
                        "per worker: test, wall, own CPU, children CPU) in DIR")
    args = parser.parse_args()
    given = args.pytest_args or ["-n", str(test_workers()), "--dist", "loadfile"]
    with tempfile.TemporaryDirectory(prefix="swarm-suite-cpu-") as tmp:
        env = {**os.environ, _OUT: tmp}
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               "-p", "benchmarks.suite_cpu", *given], env=env, check=False)
        wall = time.monotonic() - start
        print(table(Path(tmp), args.top, args.tests))
        if args.keep:
            Path(args.keep).mkdir(parents=True, exist_ok=True)
            for path in Path(tmp).glob("*.tsv"):
                (Path(args.keep) / path.name).write_text(path.read_text())
    print(f"pytest exited {done.returncode} after {wall:.0f} s of wall time")
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
