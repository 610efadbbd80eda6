"""Errors of the bag tools; each message says what was wrong and what to do."""

from __future__ import annotations

__all__ = ["BagError", "BagNotClosedError", "DiskFullError", "MissingDataError",
           "NothingToDoError"]


class BagError(Exception):
    """A bag cannot be written, read or repaired."""


class BagNotClosedError(BagError):
    """The bag's recorder did not close it (killed?): `./swarm bag repair PATH` recovers it."""


class MissingDataError(BagError):
    """The bag lacks the topics a command needs (e.g. recorded with `--record learning`)."""


class NothingToDoError(MissingDataError):
    """The bag holds nothing the command works on: no message to export, or none of the lab's
    topics that curves or trajectories are drawn from (a bag the lab did not record). The
    command exits 1 (a failed check), not 2 (an error): the bag itself is fine."""


class DiskFullError(BagError):
    """A bag could not be written: the disk is full (ENOSPC)."""
