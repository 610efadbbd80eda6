"""Checkpoint and restore of the on-board learners: a restored agent continues bit for bit."""

from __future__ import annotations

import dataclasses
import errno
import io
import json
import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robot_agent.core import pso, qnet, qtable
from robot_agent.core.checkpoint import (
    VERSION,
    Checkpoint,
    CheckpointError,
    capture,
    decode,
    encode,
    load_checkpoint,
    restore,
    save_checkpoint,
)
from robot_agent.core.fitness import FitnessAccumulator
from robot_agent.core.pso_agent import PsoAgent
from robot_agent.core.q_agent import QAgent, q_agent
from swarm_common.atomic import write_atomic
from swarm_common.rng import generator


# --- helpers -----------------------------------------------------------------------------------
def _same(a: Any, b: Any) -> bool:
    """Deep equality, bit for bit for floats and arrays (NaN equals NaN, -0.0 is not 0.0)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and np.float64(a).tobytes() == np.float64(b).tobytes()
    if isinstance(a, np.random.Generator):
        return isinstance(b, np.random.Generator) and _same(a.bit_generator.state,
                                                            b.bit_generator.state)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and _same(vars(a), vars(b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return (type(a) is type(b) and len(a) == len(b)
                and all(_same(x, y) for x, y in zip(a, b, strict=True)))
    return type(a) is type(b) and a == b


def _same_agent(a: Any, b: Any) -> None:
    """Every attribute equal, but the fitness accumulator (PSO: reset by the next settling
    step, so not in a checkpoint)."""
    assert list(vars(a)) == list(vars(b))
    for name in vars(a):
        if isinstance(getattr(a, name), FitnessAccumulator):
            continue
        assert _same(getattr(a, name), getattr(b, name)), name


def _moved(agent: Any) -> Any:
    """`agent` with its generator moved on (a restore must replace its state, not keep it)."""
    agent.rng.random(7)
    return agent


def _scans(steps: int, robots: int, seed: int) -> np.ndarray:
    """Seeded random proximities (steps, robots, 9), near obstacles now and then."""
    return generator(seed, "test.scans").random((steps, robots, 9)) ** 2


# --- PSO -------------------------------------------------------------------------------------
def _pso_agents(robots: int, particles: int, control: str, seed: int = 1,
                **settings: Any) -> list[PsoAgent]:
    params = pso.PsoParams(particles=particles, iterations=settings.pop("iterations", 3),
                           **settings.pop("params", {}))
    steps, finals = settings.pop("steps", 4), settings.pop("finals", 2)
    return [PsoAgent(i, robots, params, control, generator(seed, "agent.pso", i), steps,
                     finals) for i in range(robots)]


def _run_swarm(agents: list[PsoAgent], scans: np.ndarray, save: Path | None = None):
    """Lockstep run delivering every shared best; checkpoints of every robot at every safe
    point (files under `save`). Returns (outputs [robot][step], [(robot, step, path)])."""
    outs: list[list] = [[] for _ in agents]
    saved: list[tuple[int, int, Path]] = []
    for k in range(len(scans)):
        for a in agents:
            assert a.missing_bests() == []
            if save is not None and a.at_safe_point():
                path = save / f"r{a.robot}-k{k}.npz"
                save_checkpoint(a, path)
                saved.append((a.robot, k, path))
        step = [a.on_scan(k, scans[k, a.robot]) for a in agents]
        for a, out in zip(agents, step, strict=True):
            outs[a.robot].append(out)
        for best in (b for out in step for b in out.share):
            for other in agents:
                other.receive_best(best)
    assert all(a.done for a in agents)
    return outs, saved


@pytest.mark.parametrize(("robots", "particles", "control"), [
    (1, 4, "cc"), (2, 5, "dd"), (3, 8, "cc"), (4, 3, "dd"), (2, 6, "cd")])
def test_pso_restored_agent_continues_bit_identically(tmp_path: Path, robots: int,
                                                      particles: int, control: str) -> None:
    agents = _pso_agents(robots, particles, control)
    total = len(agents[0].tasks) * (agents[0].evaluation_steps + 1)
    scans = _scans(total, robots, seed=5)
    outs, saved = _run_swarm(agents, scans, save=tmp_path)
    iterations = agents[0].params.iterations
    assert len(saved) == robots * (iterations + 1)  # each iteration's start and the finals'
    for robot, k0, path in saved:
        checkpoint = load_checkpoint(path)
        fresh = _moved(_pso_agents(robots, particles, control)[robot])
        assert not _same(fresh.rng.bit_generator.state, checkpoint.rng)
        restore(fresh, checkpoint)
        assert fresh.at_safe_point() and fresh.safe_point_label() == checkpoint.label
        for k in range(k0, total):
            out = fresh.on_scan(k, scans[k, robot])
            assert _same(out, outs[robot][k]), (robot, k0, k)
            for best in (b for o in outs for b in o[k].share):  # what the others shared
                fresh.receive_best(best)
        assert fresh.done
        assert _same(fresh.best_position, agents[robot].best_position)
    labels = sorted(load_checkpoint(p).label["iteration"] for r, _, p in saved if r == 0)
    assert labels == list(range(iterations + 1))


def test_pso_round_trip_of_every_field(tmp_path: Path) -> None:
    agents = _pso_agents(3, 7, "cc", iterations=3)
    scans = _scans(10_000, 3, seed=6)
    k = 0
    while not (k > 0 and agents[1].at_safe_point() and agents[1].safe_point_label()
               == {"iteration": 2}):
        step = [a.on_scan(k, scans[k, a.robot]) for a in agents]
        for best in (b for out in step for b in out.share):
            for other in agents:
                other.receive_best(best)
        k += 1
    original = agents[1]
    assert original.received  # the ring's bests of iterations 0 and 1
    written = save_checkpoint(original, tmp_path / "pso.npz")
    checkpoint = load_checkpoint(tmp_path / "pso.npz")
    assert _same(dataclasses.replace(checkpoint, source=written.source), written)
    assert checkpoint.algorithm == "pso" and checkpoint.label == {"iteration": 2}
    assert checkpoint.settings["robot"] == 1 and checkpoint.settings["params"]["particles"] == 7
    assert checkpoint.rng == original.rng.bit_generator.state
    fresh = _moved(_pso_agents(3, 7, "cc")[1])
    restore(fresh, checkpoint)
    _same_agent(fresh, original)
    assert fresh.rng is not original.rng  # the agent's own generator, its state replaced


def test_pso_given_up_missing_bests_survive_a_restore() -> None:
    lone = _pso_agents(2, 4, "dd", iterations=3)[0]  # its partner never shares
    scans = _scans(10_000, 1, seed=7)
    k = 0
    while not lone.missing_bests():
        lone.on_scan(k, scans[k, 0])
        k += 1
    waiting = decode(encode(capture(lone)))
    lone.proceed_without_missing()
    given_up = decode(encode(capture(lone)))
    fresh = _moved(_pso_agents(2, 4, "dd")[0])
    restore(fresh, waiting)
    assert fresh.missing_bests() == [2, 3]
    restore(fresh, given_up)
    assert fresh.missing_bests() == []
    while not lone.done:
        for a in (lone, fresh):
            if a.missing_bests():
                a.proceed_without_missing()
        assert _same(fresh.on_scan(k, scans[k, 0]), lone.on_scan(k, scans[k, 0]))
        k += 1
    assert fresh.done


def test_pso_is_only_at_a_safe_point_at_iteration_boundaries() -> None:
    agent = _pso_agents(1, 2, "cc", iterations=2, steps=3, finals=2)[0]
    safe = []
    for k in range(len(agent.tasks) * 4):
        safe.append(agent.at_safe_point())
        agent.on_scan(k, np.zeros(9))
    per_evaluation = 4  # settling step + 3 scored steps
    # Tasks: iteration 0 (4: 2 particles x candidate + re-evaluation), iteration 1 (4), finals.
    assert [k for k, s in enumerate(safe) if s] == [0, 4 * per_evaluation, 8 * per_evaluation]
    assert not agent.at_safe_point()  # done: nothing to resume
    with pytest.raises(CheckpointError, match="not at a safe point"):
        capture(agent)


# --- Q-learning ------------------------------------------------------------------------------
Q_LEARNERS = [
    ("qlearn-table", qtable.QTableParams()),
    ("qlearn-table", qtable.QTableParams(schedule="state")),
    ("qlearn-nn", qnet.QNetParams(learning_episodes=2)),  # learning stops in mid-run
]


def _q_agent(algorithm: str, params: Any, seed: int = 2, episodes: int = 4,
             steps: int = 12) -> QAgent:
    return q_agent(algorithm, params, generator(seed, "agent.q"), episodes, steps)


@pytest.mark.parametrize(("algorithm", "params"), Q_LEARNERS)
def test_q_restored_agent_continues_bit_identically(tmp_path: Path, algorithm: str,
                                                    params: Any) -> None:
    agent = _q_agent(algorithm, params)
    total = agent.episodes * (agent.episode_steps + 1) + 1
    scans = _scans(total, 1, seed=8)[:, 0]
    outs, saved = [], []
    for k in range(total):
        if agent.at_safe_point():
            path = tmp_path / f"k{k}.npz"
            save_checkpoint(agent, path)
            saved.append((k, path))
        outs.append(agent.on_scan(k, scans[k]))
    assert agent.done
    assert [load_checkpoint(p).label for _, p in saved] == [{"episode": e} for e in range(4)]
    assert len([r for o in outs for r in o.finished]) == 4
    for k0, path in saved:
        fresh = _moved(_q_agent(algorithm, params))
        restore(fresh, load_checkpoint(path))
        for k in range(k0, total):
            assert _same(fresh.on_scan(k, scans[k]), outs[k]), (k0, k)
        assert fresh.done
        _same_agent(fresh, agent)


@pytest.mark.parametrize(("algorithm", "params"), Q_LEARNERS)
def test_q_round_trip_of_every_field(tmp_path: Path, algorithm: str, params: Any) -> None:
    agent = _q_agent(algorithm, params, episodes=3, steps=9)
    scans = _scans(100, 1, seed=9)[:, 0]
    k = 0
    while not (agent.at_safe_point() and agent.episode == 3):
        agent.on_scan(k, scans[k])
        k += 1
    save_checkpoint(agent, tmp_path / "q.npz")
    checkpoint = load_checkpoint(tmp_path / "q.npz")
    assert checkpoint.algorithm == algorithm and checkpoint.label == {"episode": 2}
    assert checkpoint.rng == agent.rng.bit_generator.state
    fresh = _moved(_q_agent(algorithm, params, episodes=3, steps=9))
    restore(fresh, checkpoint)
    _same_agent(fresh, agent)


def test_q_safe_point_is_after_the_settling_scan_not_before() -> None:
    agent = _q_agent("qlearn-table", qtable.QTableParams(), episodes=2, steps=3)
    safe = []
    for k in range(2 * 4 + 1):
        safe.append(agent.at_safe_point())
        agent.on_scan(k, np.full(9, 0.1))
    # Step 4 is the second episode's settling scan: before it the last action of episode 0
    # is still unlearnt (not safe); after it (step 5 next) it is learnt and reported.
    assert [k for k, s in enumerate(safe) if s] == [1, 5]
    assert agent.done and not agent.at_safe_point()


# --- refusals --------------------------------------------------------------------------------
@pytest.mark.parametrize(("changes", "named"), [
    ({"robot": 0}, "robot = 1"),
    ({"robots": 3}, "robots = 2"),
    ({"control": "dd"}, "control = 'cc'"),
    ({"params": {"inertia": 0.7}}, "params.inertia = 0.8"),
    ({"particles": 5}, "params.particles = 4"),
    ({"iterations": 4}, "params.iterations = 3"),
    ({"steps": 5}, "evaluation_steps = 4"),
    ({"finals": 3}, "final_evaluations = 2"),
])
def test_pso_restore_refuses_other_settings(changes: dict[str, Any], named: str) -> None:
    checkpoint = capture(_pso_agents(2, 4, "cc")[1])
    settings = {"robot": 1, "robots": 2, "particles": 4, "control": "cc", **changes}
    robot = settings.pop("robot")
    target = _pso_agents(settings.pop("robots"), settings.pop("particles"),
                         settings.pop("control"), **settings)[robot]
    before = capture(target)
    with pytest.raises(CheckpointError) as error:
        restore(target, checkpoint)
    message = str(error.value)
    assert named in message and "\n" not in message and "<memory>" in message
    assert _same(capture(target), before)  # nothing changed


def test_restore_refuses_another_algorithm_and_schedule() -> None:
    table = capture(_stepped_q("qlearn-table"))
    with pytest.raises(CheckpointError, match=r"algorithm = 'qlearn-table'.*'qlearn-nn'"):
        restore(_q_agent("qlearn-nn", qnet.QNetParams()), table)
    with pytest.raises(CheckpointError, match=r"algorithm = 'qlearn-table'.*'pso'"):
        restore(_pso_agents(1, 2, "cc")[0], table)
    with pytest.raises(CheckpointError, match=r"episodes = 4.*episodes = 5"):
        restore(_q_agent("qlearn-table", qtable.QTableParams(), episodes=5), table)
    with pytest.raises(CheckpointError, match=r"params\.schedule = 'step'"):
        restore(_q_agent("qlearn-table", qtable.QTableParams(schedule="state")), table)
    with pytest.raises(CheckpointError, match=r"params\.gamma = 0\.5.*params\.gamma = 0\.9"):
        restore(_q_agent("qlearn-table", qtable.QTableParams(gamma=0.9)), table)
    with pytest.raises(CheckpointError, match="algorithm = 'pso'"):
        restore(_q_agent("qlearn-table", qtable.QTableParams()),
                capture(_pso_agents(1, 2, "cc")[0]))


def test_restore_refuses_a_checkpoint_of_another_seed_or_robot() -> None:
    """The generator's origin is part of how an agent was built: a checkpoint of seed 1 is
    not resumed by an agent of seed 5 (the README's promise), nor robot 1's by robot 0."""
    pso_checkpoint = decode(encode(capture(_pso_agents(2, 4, "cc", seed=1)[1])))
    assert pso_checkpoint.origin == {"seed": 1, "stream": [zlib.crc32(b"agent.pso"), 1]}
    target = _pso_agents(2, 4, "cc", seed=5)[1]
    before = capture(target)
    with pytest.raises(CheckpointError) as error:
        restore(target, pso_checkpoint)
    message = str(error.value)
    assert "saved with seed = 1; this agent has seed = 5" in message and "\n" not in message
    assert _same(capture(target), before)  # nothing changed
    table = capture(_stepped_q("qlearn-table"))  # robot 0 of seed 2
    with pytest.raises(CheckpointError, match="seed = 2; this agent has seed = 3"):
        restore(_q_agent("qlearn-table", qtable.QTableParams(), seed=3), table)
    other_robot = q_agent("qlearn-table", qtable.QTableParams(),
                          generator(2, "agent.q", 1), 4, 12)
    with pytest.raises(CheckpointError, match="another robot or learner"):
        restore(other_robot, table)
    # the same seed and stream: restored
    restore(_q_agent("qlearn-table", qtable.QTableParams()), table)


def _stepped_q(algorithm: str) -> QAgent:
    params = qtable.QTableParams() if algorithm == "qlearn-table" else qnet.QNetParams()
    agent = _q_agent(algorithm, params)
    agent.on_scan(0, np.zeros(9))  # the first settling scan: now at a safe point
    return agent


def test_restore_refuses_an_inconsistent_label_without_changing_the_agent() -> None:
    checkpoint = capture(_stepped_q("qlearn-table"))
    bad = dataclasses.replace(checkpoint, label={"episode": 3})
    target = _moved(_q_agent("qlearn-table", qtable.QTableParams()))
    before = target.table.q.copy(), target.rng.bit_generator.state
    with pytest.raises(CheckpointError, match="label"):
        restore(target, bad)
    assert _same((target.table.q, target.rng.bit_generator.state), before)


# --- the file --------------------------------------------------------------------------------
@pytest.fixture
def saved_file(tmp_path: Path) -> Path:
    path = tmp_path / "agent.npz"
    save_checkpoint(_stepped_q("qlearn-nn"), path)
    return path


def _expect_error(path: Path, match: str) -> str:
    with pytest.raises(CheckpointError, match=match) as error:
        load_checkpoint(path)
    message = str(error.value)
    assert str(path) in message and "\n" not in message
    # No numpy or zipfile traceback behind it: no cause, and any context suppressed.
    assert error.value.__cause__ is None
    assert error.value.__context__ is None or error.value.__suppress_context__
    return message


@pytest.mark.parametrize("keep", [0, 10, 0.5, -1])
def test_truncated_file_is_refused(saved_file: Path, keep: float) -> None:
    data = saved_file.read_bytes()
    saved_file.write_bytes(data[: int(len(data) * keep) if isinstance(keep, float) else keep])
    _expect_error(saved_file, "not a readable checkpoint")


def test_flipped_byte_is_refused(saved_file: Path) -> None:
    data = bytearray(saved_file.read_bytes())
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as z:
        info = z.getinfo("array/hidden_weights.npy")
    # The member's data follow its local header (30 bytes, the name, the extra field).
    name_length, extra_length = np.frombuffer(
        bytes(data[info.header_offset + 26: info.header_offset + 30]), dtype="<u2").tolist()
    middle = info.header_offset + 30 + name_length + extra_length + info.compress_size // 2
    data[middle] ^= 0xFF
    saved_file.write_bytes(bytes(data))
    _expect_error(saved_file, "not a readable checkpoint")


def _rewrite(path: Path, **entries: np.ndarray) -> None:
    with np.load(path, allow_pickle=False) as npz:
        current = {name: npz[name] for name in npz.files}
    current.update(entries)
    np.savez(path, **current)


def _meta(path: Path) -> dict[str, Any]:
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(npz["meta"].tobytes())


def _meta_entry(meta: dict[str, Any]) -> np.ndarray:
    return np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


def test_wrong_version_is_refused(saved_file: Path) -> None:
    meta = _meta(saved_file)
    meta["version"] = VERSION + 1
    _rewrite(saved_file, meta=_meta_entry(meta))
    message = _expect_error(saved_file, f"version {VERSION + 1}, expected {VERSION}")
    assert "another version" in message


def test_foreign_files_are_refused(tmp_path: Path, saved_file: Path) -> None:
    other = tmp_path / "other.npz"
    other.write_bytes(b"not a checkpoint at all")
    _expect_error(other, "not a readable checkpoint")
    np.save(tmp_path / "array.npy", np.zeros(3))
    _expect_error(tmp_path / "array.npy", "single .npy array")
    np.savez(other, x=np.zeros(3))
    _expect_error(other, "no meta entry")
    np.savez(other, meta=np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _expect_error(other, "not a readable checkpoint")  # pickled data is never loaded
    meta = _meta(saved_file)
    meta["format"] = "something else"
    _rewrite(saved_file, meta=_meta_entry(meta))
    _expect_error(saved_file, "format 'something else'")


def test_inconsistent_entries_are_refused(saved_file: Path) -> None:
    original = saved_file.read_bytes()
    _rewrite(saved_file, **{"array/alpha": np.zeros(2)})
    _expect_error(saved_file, "array alpha is <f8 \\[2\\], the meta entry says")
    saved_file.write_bytes(original)
    _rewrite(saved_file, **{"array/stray": np.zeros(2)})
    _expect_error(saved_file, "not in the meta entry")
    saved_file.write_bytes(original)
    meta = _meta(saved_file)
    meta["arrays"]["missing"] = {"dtype": "<f8", "shape": [1]}
    _rewrite(saved_file, meta=_meta_entry(meta))
    _expect_error(saved_file, "array missing is missing")
    saved_file.write_bytes(original)
    meta = _meta(saved_file)
    meta["origin"] = {"seed": 2}
    _rewrite(saved_file, meta=_meta_entry(meta))
    _expect_error(saved_file, "meta.origin")


def test_missing_file_is_an_os_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.npz")


def test_file_holds_no_pickle_and_plain_json(saved_file: Path) -> None:
    with np.load(saved_file, allow_pickle=False) as npz:
        assert all(npz[name].dtype.kind in "biuf" for name in npz.files)
        meta = json.loads(npz["meta"].tobytes())
    assert meta["version"] == VERSION and meta["algorithm"] == "qlearn-nn"
    assert meta["settings"]["params"]["class"] == "QNetParams"
    assert meta["rng"]["bit_generator"] == "PCG64"
    assert isinstance(load_checkpoint(saved_file), Checkpoint)


# --- atomic writes ---------------------------------------------------------------------------
def test_write_atomic_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    write_atomic(path, b"one")
    write_atomic(str(path), b"two")
    assert path.read_bytes() == b"two"
    assert os.listdir(tmp_path) == ["f.bin"]


@pytest.mark.parametrize("failing", ["replace", "fsync", "write"])
def test_failed_write_keeps_the_old_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               failing: str) -> None:
    path = tmp_path / "agent.npz"
    agent = _stepped_q("qlearn-table")
    first = save_checkpoint(agent, path)
    for k in range(1, 14):  # on to the next episode's safe point
        agent.on_scan(k, np.full(9, 0.3))
    assert agent.at_safe_point()

    def fail(*args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    if failing == "write":
        monkeypatch.setattr("swarm_common.atomic.os.fdopen", lambda fd, mode: _FailingFile(fd))
    else:
        monkeypatch.setattr(f"swarm_common.atomic.os.{failing}", fail)
    with pytest.raises(OSError, match="No space left"):
        save_checkpoint(agent, path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["agent.npz"]
    assert _same(dataclasses.replace(load_checkpoint(path), source=first.source), first)


class _FailingFile:
    """A file whose write fails as on a full disk (and which closes its descriptor)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __enter__(self) -> _FailingFile:
        return self

    def __exit__(self, *exc: object) -> None:
        os.close(self.fd)

    def write(self, data: bytes) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")


def test_write_into_a_missing_directory_is_an_os_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_atomic(tmp_path / "no" / "f.bin", b"x")


def _write_refused(path: Path, data: bytes) -> bool:
    """Whether `write_atomic(path, data)` raises PermissionError. Root writes into read-only
    directories, so as root the write runs in a child that drops to `nobody` (65534)."""
    if os.geteuid() != 0:
        try:
            write_atomic(path, data)
        except PermissionError:
            return True
        return False
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 3
        try:
            os.setgid(65534)
            os.setuid(65534)
            write_atomic(path, data)
            code = 1
        except PermissionError:
            code = 0
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) in (0, 1), status
    return os.WEXITSTATUS(status) == 0


def test_write_into_a_read_only_directory_keeps_the_old_file() -> None:
    # In /tmp (sticky, world-traversable) rather than pytest's 0700 folder, so that `nobody`
    # is refused by the directory's mode and not on the way to it.
    folder = Path(tempfile.mkdtemp(prefix="swarm-ro-"))
    try:
        path = folder / "f.bin"
        write_atomic(path, b"old")
        folder.chmod(0o555)
        assert _write_refused(path, b"new")
        assert path.read_bytes() == b"old" and os.listdir(folder) == ["f.bin"]
    finally:
        folder.chmod(0o755)
        shutil.rmtree(folder)
