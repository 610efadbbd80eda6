"""Helpers for tests that start `python -m swarmlab run` as a process and watch it."""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

__all__ = ["alive", "pids", "wait_for"]


def wait_for(condition: Callable[[], bool], timeout: float, what: str,
             runner: subprocess.Popen[bytes] | None = None) -> None:
    """Poll `condition` until it holds; fail naming `what` after `timeout` wall seconds, or
    at once (with its stderr) if `runner` ended first."""
    deadline = time.monotonic() + timeout
    while not condition():
        if runner is not None and runner.poll() is not None:
            _, err = runner.communicate()
            pytest.fail(f"the run ended (code {runner.returncode}) before {what}:\n"
                        f"{err.decode(errors='replace')}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {what} within {timeout:.0f} s")
        time.sleep(0.05)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def pids(out: Path) -> dict[str, int]:
    """A run folder's processes.json ({} while there is none, or while it is written)."""
    try:
        return dict(json.loads((out / "processes.json").read_text()))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
