"""Bytes on a lockstep topic for the fuzz tests: a serialised message as it is or damaged."""

from __future__ import annotations

from hypothesis import strategies as st

__all__ = ["damage"]


def damage(draw: st.DrawFn, raw: bytes, ways: tuple[str, ...]) -> bytes:
    """`raw` as it is ("intact"), or drawn one of ``ways``: "cut" short, "padded" with up to
    16 bytes, "overwritten" with up to 8 bytes anywhere, "big" (marked big-endian), or
    replaced by "random" bytes (up to 100)."""
    out = bytearray(raw)
    how = draw(st.sampled_from(["intact", *ways]))
    if how == "cut":
        out = out[:draw(st.integers(0, len(out) - 1))]
    elif how == "padded":
        out += draw(st.binary(min_size=1, max_size=16))
    elif how == "overwritten":
        at = draw(st.integers(0, len(out) - 1))
        patch = draw(st.binary(min_size=1, max_size=8))
        out[at:at + len(patch)] = patch
    elif how == "big":
        out[1] = 0
    elif how == "random":
        out = bytearray(draw(st.binary(max_size=100)))
    return bytes(out)
