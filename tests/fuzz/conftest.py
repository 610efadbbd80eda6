"""Fuzz tests: the Hypothesis profiles ("ci" by default, "long" with SWARM_FUZZ_PROFILE=long;
see profiles.py)."""

from tests.fuzz.profiles import register

register()
