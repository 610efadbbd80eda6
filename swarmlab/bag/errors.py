"""Errors of the bag tools; each message says what was wrong and what to do."""

from __future__ import annotations

__all__ = ["BagError", "BagNotClosedError", "DiskFullError", "MissingDataError"]


class BagError(Exception):
    """A bag cannot be written, read or repaired."""


class BagNotClosedError(BagError):
    """The bag's recorder did not close it (killed?): `./swarm bag repair PATH` recovers it."""


class MissingDataError(BagError):
    """The bag lacks the topics a command needs (e.g. recorded with `--record learning`)."""


class DiskFullError(BagError):
    """A bag could not be written: the disk is full (ENOSPC)."""
