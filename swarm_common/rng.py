"""Seeded generators: every random draw of a run comes from one seed, per purpose and robot."""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["generator"]


def generator(seed: int, purpose: str, *index: int) -> np.random.Generator:
    """A generator for `purpose` (e.g. "world.sensor", "agent.pso") and indices (robot, run).

    Independent streams: the purpose name and the indices extend the seed's spawn key, so
    two purposes or two robots never share draws, and the same arguments give the same stream.
    """
    if seed < 0:
        raise ValueError(f"seed = {seed}: expected a non-negative integer")
    key = (zlib.crc32(purpose.encode()), *(int(i) for i in index))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))
