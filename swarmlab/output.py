"""What the processes of a run say, and why one died, told even when its log cannot be written.

`TeeGroup` is a `ProcessGroup` whose members write into a pipe; a reader thread copies the
output into the member's log file and keeps its last `TAIL_LINES` lines in
memory (`Tail`). So when a process dies, `death_report` shows its last lines and names the
cause it can see (a signal, a Python exception, a full disk) even if the disk holding the
log is full or the log is gone. `RunLog` is the runner's own log, which a full disk does not
stop either.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from swarmlab.procs import _PARENT_DEATH_EXEC, ProcessGroup, Spawned

__all__ = ["TAIL_LINES", "RunLog", "Tail", "TeeGroup", "death_cause", "death_report", "stuck_cause",
           "write_error"]

TAIL_LINES = 20  # kept in memory per process
_SHOWN = 10  # of them, in a death report
_F_SETPIPE_SZ = 1031  # Linux fcntl
_PIPE_SIZE = 1 << 20  # bytes: the default /proc/sys/fs/pipe-max-size
_LONGEST_LINE = 4096  # bytes; a longer line is cut into pieces in memory (not in the log)
# faulthandler's stack dump when a watchdog's deadline passed (swarm_common.watchdog).
_STUCK = re.compile(r"^Timeout \((\d+:\d\d:\d\d)(\.\d+)?\)!$")
_FRAME = re.compile(r'^\s*File "(.*)", line (\d+) in (\S+)$')
_DISK_FULL = re.compile(r"No space left on device|ENOSPC|Errno 28\b|Disk quota exceeded")
_EXCEPTION = re.compile(r"^([A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt|Warning)|"
                        r"[A-Za-z_][\w.]*\.[A-Z]\w*)(: .*)?$")


class Tail:
    """A log file and the last lines written to it, in memory; `log_error` is the error
    that stopped the writing to the file (then only memory has what came after)."""

    def __init__(self, path: Path, lines: int = TAIL_LINES) -> None:
        self.path = path
        self.lines: deque[str] = deque(maxlen=lines)
        self.log_error: OSError | None = None
        self._file: IO[bytes] | None = open(path, "wb", buffering=0)  # readable as written
        self._lock = threading.Lock()
        self._readers: list[threading.Thread] = []

    def follow(self, *pipes: IO[bytes] | None) -> None:
        """Read each pipe to its end in a thread of its own."""
        for pipe in pipes:
            if pipe is not None:
                t = threading.Thread(target=self._read, args=(pipe,), daemon=True,
                                     name=f"tee {self.path.name}")
                t.start()
                self._readers.append(t)

    def _read(self, pipe: IO[bytes]) -> None:
        partial = b""
        try:
            while chunk := os.read(pipe.fileno(), 65536):  # what is there, up to 64 KiB
                with self._lock:
                    self._write(chunk)
                    *whole, partial = (partial + chunk).split(b"\n")
                    while len(partial) > _LONGEST_LINE:
                        whole.append(partial[:_LONGEST_LINE])
                        partial = partial[_LONGEST_LINE:]
                    self.lines.extend(line.decode(errors="replace").rstrip("\r")
                                      for line in whole)
        except (OSError, ValueError):  # the pipe was closed under us
            pass
        finally:
            with self._lock:
                if partial:
                    self.lines.append(partial.decode(errors="replace"))
            pipe.close()

    def _write(self, chunk: bytes) -> None:
        if self._file is None:
            return
        try:
            self._file.write(chunk)
        except OSError as exc:  # e.g. ENOSPC: memory keeps the rest
            self.log_error = exc
            self._close_file()

    def _close_file(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self.log_error = self.log_error or exc
            self._file = None

    def wait(self, timeout: float = 2.0) -> None:
        """Until every pipe is read to its end (the process and its children closed it), at
        most `timeout` s."""
        for t in self._readers:
            t.join(timeout)

    def close(self, timeout: float = 2.0) -> None:
        self.wait(timeout)
        with self._lock:
            self._close_file()

    def last(self, n: int = _SHOWN) -> list[str]:
        with self._lock:
            return list(self.lines)[-n:]


@dataclass
class TeeGroup(ProcessGroup):
    """A ProcessGroup whose members' output goes through `Tail`s (see the module)."""

    tails: dict[int, Tail] = field(default_factory=dict)  # pid -> its output

    def spawn(self, name: str, argv: Sequence[str], *, python_module: bool = True,
              capture: bool = False, log_name: str | None = None) -> Spawned:
        """`ProcessGroup.spawn`, but for the log: stdout and stderr (merged, in order) go
        into a pipe that a `Tail` reads. The member holds the pipe's read end open too, so
        that if this process dies (SIGKILL) its writes still land in the pipe's buffer
        instead of failing with EPIPE while it shuts down (the recorder closing its bag)."""
        if capture or self.log_dir is None:
            return super().spawn(name, argv, python_module=python_module, capture=capture,
                                 log_name=log_name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        tail = Tail(self.log_dir / f"{log_name or name}.log")
        read, write = os.pipe()
        with contextlib.suppress(OSError):  # room for a shutdown's output with no reader
            fcntl.fcntl(write, _F_SETPIPE_SZ, _PIPE_SIZE)
        cmd = [sys.executable, "-m", *argv] if python_module else list(argv)
        if self.death_signal is not None:  # as ProcessGroup.spawn does, which see
            cmd = [sys.executable, "-I", "-S", "-c", _PARENT_DEATH_EXEC,
                   str(int(self.death_signal)), str(os.getpid()), *cmd]
        keep = (read,) if self.lease is None else (read, self.lease.fileno())
        try:
            popen = subprocess.Popen(cmd, env=self.env, stdout=write, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     pass_fds=keep)
        except BaseException:
            os.close(read)
            tail.close(0.0)
            raise
        finally:
            os.close(write)
        member = Spawned(name, popen, tail.path)
        self.members.append(member)
        tail.follow(open(read, "rb", buffering=0))
        self.tails[member.pid] = tail
        return member

    def tail(self, member: Spawned, timeout: float = 2.0) -> Tail | None:
        """The output of `member` once its pipes are read to the end (at most `timeout` s)."""
        tail = self.tails.get(member.pid)
        if tail is not None:
            tail.wait(timeout)
        return tail

    def close(self, timeout: float = 2.0) -> None:
        """Finish every log (after `stop`)."""
        for tail in self.tails.values():
            tail.close(timeout)


def death_cause(code: int | None, lines: Sequence[str], log_error: OSError | None = None
                ) -> str:
    """What the end of a process's output and its exit code say about why it died ("" if
    nothing): the signal, the Python exception's last line, a full disk."""
    causes = []
    if code is not None and code < 0:
        try:
            causes.append(f"killed by {signal.Signals(-code).name}")
        except ValueError:
            causes.append(f"killed by signal {-code}")
    exception = next((s.strip() for s in reversed(lines) if _EXCEPTION.match(s.strip())), "")
    traceback = any(s.startswith(("Traceback (most recent call last)", '  File "'))
                    for s in lines)  # the head of a long one may be out of the tail
    if exception and traceback:
        causes.append(exception)
    full = log_error is not None and log_error.errno in (errno.ENOSPC, errno.EDQUOT)
    if full or any(_DISK_FULL.search(s) for s in lines):
        causes.append("the disk is full")
    return "; ".join(causes)


def stuck_cause(log: Path | None) -> str:
    """What a watchdog's stack dump at the end of `log` says ("" if there is none): the stage
    it was stuck in, for how long, and the innermost function of the main thread."""
    from swarm_common.watchdog import STAGE_PREFIX

    if log is None:
        return ""
    try:
        if not log.is_file():  # e.g. a log pointed at /dev/full: reading it never ends
            return ""
        with open(log, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 65536))
            lines = f.read(65536).decode(errors="replace").splitlines()
    except OSError:
        return ""
    heads = [i for i, line in enumerate(lines) if _STUCK.match(line.strip())]
    if not heads:
        return ""
    dump = lines[heads[-1]:]
    match = _STUCK.match(dump[0].strip())
    assert match is not None
    frames = [m.groups() for line in dump[1:] if (m := _FRAME.match(line))]
    stage = next((func[len(STAGE_PREFIX):] for _, _, func in frames
                  if func.startswith(STAGE_PREFIX)), "a stage")
    where = ""
    if frames:
        path, line, func = frames[0]
        where = f" inside {func} ({Path(path).name}:{line})"
    return (f"stuck in {stage} for {match.group(1)}{where}: its watchdog ended it "
            f"(watchdog_timeout; the stacks are in its log)")


def death_report(dead: Sequence[Spawned], group: ProcessGroup, note: str = "") -> str:
    """Which processes died, how, why (as far as can be seen) and their last lines."""
    parts = []
    for m in dead:
        code = m.popen.returncode
        tail = group.tail(m) if isinstance(group, TeeGroup) else None
        log_error = tail.log_error if tail is not None else None
        if tail is not None:
            lines = tail.last()
            where = (f"its log ({m.log_path}) could not be written "
                     f"({_reason(log_error)}); its last lines, kept in memory:"
                     if log_error is not None else f"the end of its log ({m.log_path}):")
        else:
            lines, where = _read_tail(m.log_path)
        cause = stuck_cause(m.log_path) or death_cause(code, lines, log_error)
        shown = "\n    ".join(lines) if lines else "(no output)"
        parts.append(f"{m.name} (pid {m.pid}) exited with code {code}"
                     f"{f' ({cause})' if cause else ''}; {where}\n    {shown}")
    head = "a process of the run died, so the run was stopped"
    if note:
        head = f"a process of the run died and {note}, so the run was stopped"
    return f"{head}:\n" + "\n".join(parts)


def _read_tail(path: Path | None) -> tuple[list[str], str]:
    if path is None:
        return [], "it had no log"
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        return [], f"its log ({path}) cannot be read ({_reason(exc)})"
    return text.strip().splitlines()[-_SHOWN:], f"the end of its log ({path}):"


def _reason(exc: BaseException | None) -> str:
    if exc is None:
        return "unknown error"
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


_WRITE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG,
                 errno.EACCES, errno.EPERM}


def write_error(out: Path, exc: OSError) -> str:
    """One line for an OSError met while writing the run folder `out` (or elsewhere)."""
    reason = _reason(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        reason += " (the disk is full: free some space, or pass another --out)"
    name = exc.filename
    if name is not None:
        path = Path(os.fsdecode(name))
        if path == out or out in path.parents:
            inside = "" if path == out else f" ({path.relative_to(out)})"
            return f"cannot write the run folder {out}{inside}: {reason}"
        return f"cannot write {path}: {reason}"
    if exc.errno in _WRITE_ERRORS:
        return f"cannot write the run folder {out}: {reason}"
    return reason


class RunLog:
    """`logs/run.log`, this process's own log: the progress line whenever the evaluations
    received changed (at most once a second), and how the run ended, also where no
    terminal is left to tell (SIGHUP)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: Any = open(path, "a", buffering=1)  # line-buffered: readable while running
        self.error: OSError | None = None  # what stopped the writing (e.g. a full disk)
        self._evaluations = -1
        self._last = -math.inf
        self._previous = ""

    def progress(self, evaluations: int, line: str) -> None:
        now = time.monotonic()
        if evaluations != self._evaluations and now - self._last >= 1.0:
            self.write(line)
            self._evaluations, self._last = evaluations, now

    def write(self, text: str) -> None:
        if text != self._previous and self._file is not None:
            try:  # the terminal still tells what this log cannot
                self._file.write(f"[{time.strftime('%H:%M:%S')}] {text}\n")
            except OSError as exc:
                self.error = exc
                self.close()
            self._previous = text

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self.error = self.error or exc
            self._file = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
