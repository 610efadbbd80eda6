"""The Hypothesis profiles of the fuzz tests, and each property's budget of examples.

    ci    (default) derandomized: the same examples on every run (a fixed seed per test),
          each property its `examples(n)` = n examples, no deadline, no example database
    long  random: every property tries `examples(n)` = n x SWARM_FUZZ_SCALE (default 10)
          examples, a new draw each run (`./swarm bench fuzz` runs this one)

The profile is SWARM_FUZZ_PROFILE's value (default "ci"); conftest.py loads it. A failure
prints the blob that replays it (`@reproduce_failure`), in both profiles.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

__all__ = ["PROFILE", "examples", "note_examples", "register"]

PROFILES = ("ci", "long")
PROFILE = os.environ.get("SWARM_FUZZ_PROFILE", "ci")
if PROFILE not in PROFILES:
    raise ValueError(f"SWARM_FUZZ_PROFILE={PROFILE!r}: expected one of {', '.join(PROFILES)}")
SCALE = int(os.environ.get("SWARM_FUZZ_SCALE", "10"))

# Generating a mutated bag or a nested YAML text takes a while, and fuzzing means large
# inputs: these health checks would only complain about the point of the exercise.
_QUIET = (HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example)


def examples(ci: int) -> int:
    """A property's number of examples: `ci` in the ci profile, SCALE x more in long."""
    return ci if PROFILE == "ci" else ci * SCALE


def note_examples(test: str, n: int) -> None:
    """For a test that runs Hypothesis inside (no statistics of its own): tell `./swarm bench
    fuzz` how many examples it tried (a line in the file SWARM_FUZZ_REPORT names, if set)."""
    report = os.environ.get("SWARM_FUZZ_REPORT")
    if report:
        with open(report, "a") as f:
            f.write(f"{test} {n}\n")


def register() -> None:
    settings.register_profile("ci", derandomize=True, database=None, deadline=None,
                              max_examples=100, print_blob=True,
                              suppress_health_check=_QUIET)
    settings.register_profile("long", derandomize=False, database=None, deadline=None,
                              max_examples=100 * SCALE, print_blob=True,
                              suppress_health_check=_QUIET)
    settings.load_profile(PROFILE)
