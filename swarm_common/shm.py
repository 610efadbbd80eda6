"""Fast DDS's shared-memory segments that dead processes left in /dev/shm, removed.

A participant on Fast DDS's shared-memory transport (which rmw_fastrtps always adds with
localhost discovery, whatever FASTDDS_BUILTIN_TRANSPORTS says) keeps its outgoing samples
in a segment of its own, `/dev/shm/fastrtps_<16 hex>` (about 0.5 MB), beside a lock file
`..._el` that it holds locked (flock) while it lives. A participant that ends without its
teardown, killed or ended with `os._exit` as the lab's nodes are, leaves both
behind: one run of the test suite left 736 files, 113 MB of a RAM-backed file system, and a
sweep of a thousand runs would leave gigabytes. `remove_zombie_segments` removes the
segments whose lock nobody holds, as Fast DDS's own `fastdds shm clean` does; written here
because that tool is a script of its own (a Python start, ~0.15 CPU s, per call) and also
removes ports, whose names are reused: a port is left to Fast DDS, which takes over a dead
one itself when it opens it. A segment is touched only `MIN_AGE` seconds after its lock
file was made (its owner makes the file, then locks it), and names are never reused.
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

__all__ = ["MIN_AGE", "SHM_DIR", "remove_zombie_segments"]

SHM_DIR = Path("/dev/shm")
MIN_AGE = 10.0  # s: a younger lock file may be one whose owner has not locked it yet
_SEGMENT_LOCK = re.compile(r"fastrtps_[0-9a-z]{16}_el")


def _locked(path: Path) -> bool:
    """Whether some process holds a lock on `path` (True also if it cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing drops the test lock
    return False


def remove_zombie_segments(shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
                           now: float | None = None) -> int:
    """Remove the Fast DDS segments in `shm_dir` whose lock file is older than `min_age`
    seconds and locked by nobody; how many were removed. Never raises: a file that goes
    away or cannot be removed meanwhile is left."""
    now = time.time() if now is None else now
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0
    removed = 0
    for name in names:
        if not _SEGMENT_LOCK.fullmatch(name):
            continue
        lock = shm_dir / name
        try:
            if now - lock.lstat().st_mtime < min_age or _locked(lock):
                continue
            (shm_dir / name[:-3]).unlink(missing_ok=True)  # the segment, then its lock
            lock.unlink(missing_ok=True)
        except OSError:
            continue
        removed += 1
    return removed
