"""The fuzz tests (tests/fuzz) at length: how many examples each property tried, how long.

    ./swarm bench fuzz [--profile long] [--scale 10] [-k EXPR] [--no-ros]

Runs pytest on tests/fuzz in a child process under the Hypothesis profile `--profile`
(default "long": random, each property `--scale` times its ci examples; "ci": the fixed,
derandomized set the test suite runs), then prints one row per test (property): the
examples it tried (passing, failing, and invalid ones: filtered out, or too large), in
which phases, its wall time, and the outcome; then the totals. A failure prints the
falsifying example and the `@reproduce_failure` blob above the table; the exit code is
then 1.
"""

from __future__ import annotations

import argparse
import base64
import os
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Row", "main", "rows"]

ROOT = Path(__file__).resolve().parent.parent
_COUNTS = re.compile(r"(\d+) passing, (\d+) failing, and (\d+) invalid")
_PHASE = re.compile(r"during (\w+) phase")


@dataclass
class Row:
    test: str  # module::function
    passing: int
    failing: int
    invalid: int
    phases: str  # e.g. "generate, shrink"
    seconds: float
    outcome: str  # passed, failed, xfailed, skipped

    @property
    def tried(self) -> int:
        return self.passing + self.failing + self.invalid


def rows(junit: Path, noted: Path | None = None) -> list[Row]:
    """One row per test case of pytest's JUnit XML, with Hypothesis' statistics of it (the
    `hypothesis-statistics-<nodeid>` properties) or, for a test that runs Hypothesis inside
    (the world node's), the count it wrote to `noted` (`tests.fuzz.profiles.note_examples`)."""
    root = ET.parse(junit).getroot()
    inner = {}
    if noted is not None and noted.exists():
        for line in noted.read_text().splitlines():
            test, _, n = line.rpartition(" ")
            inner[test] = int(n)
    stats = {p.get("name", "").removeprefix("hypothesis-statistics-"):
             base64.b64decode(p.get("value", "")).decode()
             for p in root.iter("property") if p.get("name", "").startswith("hypothesis-")}
    out = []
    for case in root.iter("testcase"):
        module = case.get("classname", "").rsplit(".", 1)[-1]
        name = case.get("name", "")
        nodeid = next((k for k in stats if k.endswith(f"{module}.py::{name}")), None)
        text = stats.get(nodeid or "", "")
        counts = [tuple(map(int, m)) for m in _COUNTS.findall(text)]
        passing, failing, invalid = (sum(c[i] for c in counts) for i in range(3))
        phases = ", ".join(dict.fromkeys(_PHASE.findall(text)))
        if not counts and f"{module}::{name}" in inner:
            passing, phases = inner[f"{module}::{name}"], "inner @given"
        outcome = "passed"
        for tag, label in (("failure", "failed"), ("error", "error"), ("skipped", "skipped")):
            element = case.find(tag)
            if element is not None:
                outcome = "xfailed" if tag == "skipped" and "xfail" in (
                    element.get("type", "") + element.get("message", "")) else label
        out.append(Row(f"{module}::{name}", passing, failing, invalid, phases,
                       float(case.get("time", 0.0)), outcome))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench fuzz", description=__doc__.split(
        "\n\n")[0] if __doc__ else None)
    p.add_argument("--profile", choices=["ci", "long"], default="long",
                   help="Hypothesis profile (default long)")
    p.add_argument("--scale", type=int, default=10,
                   help="long profile: examples per property, times its ci count (default 10)")
    p.add_argument("-k", dest="select", metavar="EXPR", help="only the tests pytest -k selects")
    p.add_argument("--no-ros", action="store_true",
                   help="leave out the test that starts a world process (-m 'not ros')")
    args = p.parse_args(argv)
    if args.scale < 1:
        p.error(f"--scale {args.scale}: expected 1 or more")
    with tempfile.TemporaryDirectory(prefix="bench-fuzz-") as folder:
        junit, noted = Path(folder) / "fuzz.xml", Path(folder) / "inner.txt"
        env = dict(os.environ, SWARM_FUZZ_PROFILE=args.profile,
                   SWARM_FUZZ_SCALE=str(args.scale), SWARM_FUZZ_REPORT=str(noted))
        cmd = [sys.executable, "-m", "pytest", "tests/fuzz", "-q", "-p", "no:cacheprovider",
               "--junitxml", str(junit), "-o", "junit_logging=no", "--tb=short"]
        if args.select:
            cmd += ["-k", args.select]
        if args.no_ros:
            cmd += ["-m", "not slow and not ros"]
        print(f"profile {args.profile}" + (f", x{args.scale} the ci examples"
                                            if args.profile == "long" else "")
              + f": {' '.join(cmd[1:])}", flush=True)
        start = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if not junit.exists():
            print(done.stdout + done.stderr, file=sys.stderr)
            return 2
        table = rows(junit, noted)
    if done.returncode not in (0, 5):  # a failure: pytest's own report first
        print(done.stdout[-20_000:])
    width = max((len(r.test) for r in table), default=8)
    print(f"{'test':<{width}} {'examples':>8} {'invalid':>7} {'failing':>7} "
          f"{'seconds':>8}  {'outcome':<8} phases")
    for r in table:
        print(f"{r.test:<{width}} {r.passing:>8} {r.invalid:>7} {r.failing:>7} "
              f"{r.seconds:>8.2f}  {r.outcome:<8} {r.phases}")
    total = sum(r.tried for r in table)
    print(f"{len(table)} tests, {total} examples in {sum(r.seconds for r in table):.1f} s "
          f"of tests ({wall:.1f} s wall with collection and start-up); "
          f"{sum(r.outcome in ('failed', 'error') for r in table)} failed")
    return 0 if done.returncode in (0, 5) else 1


if __name__ == "__main__":
    raise SystemExit(main())
