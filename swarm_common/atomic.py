"""Atomic file replacement: a reader sees the old file or the new one, never a torn mix.

`write_atomic` writes the bytes to a temporary file in the target's directory (same file
system, so the rename cannot turn into a copy), makes them durable (`os.fsync`), renames the
file onto the target (`os.replace`, atomic on POSIX), then makes the rename durable by
syncing the directory. If anything fails before the rename, the temporary file is removed and
an existing target is untouched.
"""

from __future__ import annotations

import contextlib
import os
import secrets

__all__ = ["write_atomic"]


def _create_temporary(directory: str, name: str) -> tuple[int, str]:
    """A new file next to the target, opened for writing (mode 0666 less the umask)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        temporary = os.path.join(directory, f".{name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(temporary, flags, 0o666), temporary
        except FileExistsError:  # a name clash of random names: draw again
            continue
    raise FileExistsError(f"write_atomic: no free temporary name in {directory}")


def _fsync_directory(directory: str) -> None:
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace the file `path` by `data`, atomically and durably.

    Errors (ENOSPC, EACCES, a missing directory, ...) propagate as `OSError`; when one comes
    before the rename, no temporary file is left behind and an old `path` keeps its content.
    """
    target = os.path.abspath(os.fspath(path))
    directory, name = os.path.split(target)
    fd, temporary = _create_temporary(directory, name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    _fsync_directory(directory)
