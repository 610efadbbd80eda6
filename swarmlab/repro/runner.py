"""The experiments' runner: the tasks of some rows in J processes, or on a Dask cluster,
longest first, merged into rows as they finish; the same numbers whatever J or the cluster.
"""

from __future__ import annotations

import functools
import hashlib
import json
import multiprocessing as mp
import queue
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from swarm_batch.rows import Row, RowResult, Settings, Task, merge_tasks
from swarm_batch.tasks import run_task
from swarm_common.layout import PURE
from swarmlab.repro.plan import plan_tasks, task_share
from swarmlab.repro.progress import ProgressBar

__all__ = ["code_fingerprint", "run_rows"]

def _job(task: Task, settings: Settings, q: Any) -> RowResult:
    """A task in a worker process; progress goes to the parent through `q`."""
    pending = 0
    share = task_share(task, settings)

    def progress(n: int) -> None:
        nonlocal pending
        pending += n
        if pending >= 500:
            q.put((task.key, pending, share))
            pending = 0

    return run_task(task, settings, progress)


class _Rows:
    """Collects tasks' results; a row is done (`on_done`) when all its tasks are."""

    def __init__(self, tasks: list[Task], on_done: Callable[[RowResult], None] | None,
                 bar: ProgressBar | None) -> None:
        self.expected = {t.key: sum(1 for u in tasks if u.key == t.key) for t in tasks}
        self.parts: dict[str, list[tuple[Task, RowResult]]] = {k: [] for k in self.expected}
        self.results: dict[str, RowResult] = {}
        self.on_done, self.bar = on_done, bar

    def add(self, task: Task, result: RowResult) -> None:
        parts = self.parts[task.key]
        parts.append((task, result))
        if len(parts) < self.expected[task.key]:
            return
        res = merge_tasks(parts)
        self.results[task.key] = res
        if self.bar:
            self.bar.finish(task.key)
        if self.on_done:
            self.on_done(res)


def run_rows(rows: list[Row], settings: Settings, jobs: int = 1,
             on_done: Callable[[RowResult], None] | None = None,
             bar: ProgressBar | None = None, cluster: str | None = None) -> dict[str, RowResult]:
    """Run `rows` in `jobs` processes (or on the Dask cluster at ``cluster``), longest
    tasks first, and return their results: the same numbers whatever `jobs` or the cluster.
    """
    if cluster is not None:
        return _run_on_cluster(rows, settings, cluster, on_done, bar)
    tasks = plan_tasks(rows, settings, jobs)
    collect = _Rows(tasks, on_done, bar)
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            progress: Callable[[int], None] | None = None
            if bar is not None:
                progress = functools.partial(bar.advance, task.key,
                                             share=task_share(task, settings))
            collect.add(task, run_task(task, settings, progress))
        return collect.results
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures: dict[Future[RowResult], Task] = {
                pool.submit(_job, task, settings, q): task for task in tasks}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        key, n, share = q.get_nowait()
                    except queue.Empty:
                        break
                    if bar:
                        bar.advance(key, n, share)
                for fut in done:
                    collect.add(futures[fut], fut.result())
    return collect.results


@functools.cache
def code_fingerprint() -> str:
    """A hash of everything a row's numbers depend on besides its settings: the sources of
    the pure cores (the learners, the engines), this package, and the numerical libraries'
    versions."""
    import numba
    import scipy

    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256(f"numpy {np.__version__} numba {numba.__version__} "
                            f"scipy {scipy.__version__}".encode())
    for folder in (*PURE, "swarmlab/repro"):
        for path in sorted((root / folder).glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _cluster_task(task: Task, settings: Settings, fingerprint: str) -> RowResult:
    """`run_task` on a cluster worker, which must run the client's code (same numbers)."""
    if code_fingerprint() != fingerprint:
        raise RuntimeError(
            "this Dask worker's checkout or libraries differ from the client's (its numbers "
            "would too): start the workers from the same commit with ./swarm exec")
    return run_task(task, settings)


def _run_on_cluster(rows: list[Row], settings: Settings, address: str,
                    on_done: Callable[[RowResult], None] | None,
                    bar: ProgressBar | None) -> dict[str, RowResult]:
    """The tasks as Dask tasks on the scheduler at ``address`` (its workers need this
    checkout and its venv: `./swarm exec dask worker ADDRESS --nthreads 1`)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SystemExit("--cluster needs Dask's distributed package (requirements/"
                         "direct.txt): run ./swarm setup") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise SystemExit(f"--cluster {address}: no Dask scheduler there ({e})") from None
    with client:
        workers = max(1, sum(client.nthreads().values()))
        tasks = plan_tasks(rows, settings, workers)
        collect = _Rows(tasks, on_done, bar)
        tag = hashlib.sha256(json.dumps(asdict(settings), sort_keys=True).encode()).hexdigest()
        futures = {client.submit(_cluster_task, task, settings, code_fingerprint(), pure=False,
                                 key=f"table4-{task.key}-{task.first}-{task.end}-{tag[:12]}",
                                 priority=len(tasks) - i): task
                   for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            task = futures[fut]
            if bar:
                bar.advance(task.key, bar.total[task.key], task_share(task, settings))
            collect.add(task, fut.result())
    return collect.results
