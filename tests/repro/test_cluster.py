"""`./swarm repro table4 --cluster`: a Dask scheduler and two workers (the README's commands,
on localhost only), the same table as `--jobs 1`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarmlab import toolchain
from tests.repro.test_table4 import TINY, _arrays, _csv, _run

TIMEOUT = 120.0  # s for the scheduler and the workers to come up


def _start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=toolchain.ROOT,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in reversed(procs):  # workers first, then the scheduler
        if p.poll() is None:
            os.kill(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


def _wait_for_workers(address: str, workers: int) -> None:
    from distributed import Client

    with Client(address, timeout="60s") as client:
        client.wait_for_workers(workers, timeout=TIMEOUT)


def test_two_worker_cluster_makes_the_table_of_one_process(tmp_path: Path) -> None:
    file = tmp_path / "scheduler.json"
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(file)], tmp_path / "scheduler.log")]
    try:
        deadline = time.monotonic() + TIMEOUT
        while not file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(_start(["worker", address, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}"],
                                tmp_path / f"worker{i}.log"))
        _wait_for_workers(address, 2)
        # --scale 0.01, a few runs; qnet-4's 12 runs are 2 blocks, split over the workers.
        argv = [*TINY, "--scale", "0.01", "--runs", "2", "qnet-4=12", "--rows", "pso-cd-1",
                "qtable-4", "qnet-1", "qnet-4"]
        local, remote = tmp_path / "local", tmp_path / "cluster"
        assert _run([*argv, "--jobs", "1", "--out", str(local)]) == 0
        assert _run([*argv, "--cluster", address, "--out", str(remote)]) == 0
        # A worker whose code differs from the client's refuses (its numbers would differ).
        from distributed import Client

        from swarm_batch.rows import Settings, Task
        from swarmlab.repro.runner import _cluster_task

        with Client(address, timeout="60s") as client:
            future = client.submit(_cluster_task, Task("qtable-4", 0, 1), Settings(), "other")
            with pytest.raises(RuntimeError, match="differ from the client"):
                future.result(timeout=TIMEOUT)
    finally:
        _stop(procs)
    for key, row in _csv(local / "table4.csv").items():
        assert _csv(remote / "table4.csv")[key]["mean"] == row["mean"], key
    a, b = _arrays(local), _arrays(remote)
    assert set(a) == set(b) == {"pso-cd-1", "qtable-4", "qnet-1", "qnet-4"}
    for key in a:
        for name in a[key]:
            np.testing.assert_array_equal(b[key][name], a[key][name], err_msg=f"{key} {name}")
    assert json.loads(str(np.load(remote / "rows" / "qnet-4.npz")["meta"]))["tasks"] == 2
