"""Checkpoint and restore of one agent's learner at a safe point (pure; no ROS).

A checkpoint is everything the agent's next scans depend on, so that a restored agent, fed
the same scans (and, for PSO, the same shared bests) as the original from the safe point on,
answers with bit-identical commands, Evaluations and shared bests:

- PSO (`PsoAgent`): the whole swarm state (positions, velocities, personal bests, their
  fitness and evaluation counts, pending candidate fitness), the other robots' bests received
  so far (`received`), the schedule position (`task_index`, the `evaluation` counter, the
  iteration whose missing bests were given up on, `best_position`), the generator state.
- Q-learning (`QAgent`): the table (Q, alpha, T, update count) or the network (weights,
  biases, alpha, T, step and episode counts), the episode counter and the episode's running
  sums, the generator state.
- Both: the settings the agent was built from (robot, robots, learner parameters, control,
  schedule lengths) and the origin of its generator (`origin`: the seed and the stream of its
  `SeedSequence`, i.e. the run's seed, the learner and the robot); a restore into an agent
  built otherwise (another seed included) is refused, naming the mismatch.

Safe points (`agent.at_safe_point()`) are the moments where nothing is half-done:

- PSO: an iteration boundary, i.e. the first evaluation of an iteration (or of the finals)
  comes next (``step_in_task == -1``): the last evaluation of iteration t is recorded and its
  best shared, and the move of iteration t + 1 (which draws from the generator and reads the
  neighbours' bests) happens only on the next scan, the settling step. Bests of iteration t
  that arrive after the checkpoint must be delivered again to a restored agent (the restored
  agent's `missing_bests()` asks for them, as the original's would).
- Q-learning: right *after* an episode's settling scan, not before it. Before it
  (``step_in_episode == -1``) the episode's last action is still unlearnt: its reward is the
  consequence seen in the settling scan, which is also when the episode's Evaluation comes
  out. After it, that action is learnt, the Evaluation is out, the new episode's id has been
  answered and nothing of the new episode has been acted: ``step_in_episode == 0`` and no
  previous action is pending (``prev_state is None``).

File format: one ``.npz`` archive (no pickle: only bool, integer and float arrays) with a
``meta`` entry, the UTF-8 JSON of {format, version, algorithm, settings, label, rng (the
generator's ``bit_generator.state``), origin, scalars, and the dtype and shape of every
array}, and
one entry per array: ``array/NAME`` (shapes fixed by the settings) and ``list/NAME`` (first
axis a count that may vary, e.g. the received bests). It is written through `write_atomic`,
so a crash while saving leaves the previous checkpoint intact. A file that cannot be read as
such (truncated, corrupt, another format version) raises `CheckpointError` naming the file.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from swarm_common.atomic import write_atomic
from swarm_common.config import to_mapping

__all__ = [
    "FORMAT",
    "VERSION",
    "Checkpoint",
    "CheckpointError",
    "Checkpointable",
    "LearnerState",
    "capture",
    "decode",
    "encode",
    "load_checkpoint",
    "origin",
    "restore",
    "save_checkpoint",
]

FORMAT = "swarm-learner-checkpoint"
VERSION = 3  # 2: meta.reported; 3: meta.origin
_KINDS = "biuf"  # bool, signed and unsigned integers, floats: nothing that needs pickle


class CheckpointError(Exception):
    """A checkpoint cannot be taken, read, or restored into this agent (one-line message)."""


class LearnerState(NamedTuple):
    """An agent's mutable learning state: JSON scalars, fixed-shape arrays, and lists (arrays
    whose first axis is a count that may vary)."""

    scalars: dict[str, Any]
    arrays: dict[str, np.ndarray]
    lists: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """One agent's learner at a safe point, as saved (or read back from `source`)."""

    algorithm: str  # "pso", "qlearn-table" or "qlearn-nn"
    settings: dict[str, Any]  # the JSON form of `agent.checkpoint_settings()`
    label: dict[str, int]  # `agent.safe_point_label()`, e.g. {"iteration": 3}
    rng: dict[str, Any]  # the generator's `bit_generator.state`
    state: LearnerState
    source: str = "<memory>"
    reported: int = 0  # `agent.last_reported()`: the id of the last Evaluation reported
    # The generator's seed and stream ({"seed", "stream"}, `origin`); None: not known.
    origin: dict[str, Any] | None = None


@runtime_checkable
class Checkpointable(Protocol):
    """What a learner offers for checkpoints (optional; `PsoAgent` and `QAgent` do, in their
    block "checkpoint")."""

    rng: np.random.Generator

    def at_safe_point(self) -> bool: ...

    def safe_point_label(self) -> dict[str, int]: ...

    def last_reported(self) -> int:
        """At a safe point: the evaluation id of the last Evaluation reported (0: none)."""
        ...

    def checkpoint_settings(self) -> dict[str, object]: ...

    def checkpoint_state(
        self,
    ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, np.ndarray]]: ...

    def restore_state(self, label: dict[str, int], scalars: dict[str, Any],
                      arrays: dict[str, np.ndarray], lists: dict[str, np.ndarray]) -> None: ...


# --- taking and restoring ---------------------------------------------------------------------
def _plain(value: Any) -> Any:
    """The JSON form of settings and scalars (dataclasses as their fields plus "class")."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain({"class": type(value).__name__, **to_mapping(value)})
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _json(value: Any) -> Any:
    """`_plain`, then through JSON and back: exactly what a file would give."""
    return json.loads(json.dumps(_plain(value)))


def origin(rng: np.random.Generator) -> dict[str, Any] | None:
    """Where a generator's draws come from: {"seed": its SeedSequence's entropy (the run's
    seed, for `swarm_common.rng.generator`), "stream": its spawn key (the purpose and the
    robot)}; None for a generator not made from a SeedSequence."""
    seq = getattr(rng.bit_generator, "seed_seq", None)
    if not isinstance(seq, np.random.SeedSequence):
        return None
    return {"seed": _json(seq.entropy), "stream": _json(list(seq.spawn_key))}


def capture(agent: Checkpointable) -> Checkpoint:
    """The agent's checkpoint now (copies); raises `CheckpointError` if not at a safe point."""
    if not agent.at_safe_point():
        raise CheckpointError(
            f"{type(agent).__name__} is not at a safe point (PSO: an iteration boundary; "
            "Q-learning: just after an episode's settling scan): save when "
            "agent.at_safe_point() is true")
    settings = _json(agent.checkpoint_settings())
    scalars, arrays, lists = agent.checkpoint_state()
    return Checkpoint(
        algorithm=str(settings["algorithm"]), settings=settings,
        label=_json(agent.safe_point_label()), rng=_json(agent.rng.bit_generator.state),
        state=LearnerState(_json(scalars), {k: np.array(v) for k, v in arrays.items()},
                           {k: np.array(v) for k, v in lists.items()}),
        reported=int(agent.last_reported()), origin=origin(agent.rng))


def _flatten(settings: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _settings_mismatch(saved: dict[str, Any], current: dict[str, Any]) -> str | None:
    """None if equal, else "saved with a = 1, b = 2; this agent has a = 3, b = 4"."""
    if saved.get("algorithm") != current.get("algorithm"):
        keys = ["algorithm"]
        old, new = saved, current
    else:
        old, new = _flatten(saved), _flatten(current)
        keys = [k for k in sorted(old.keys() | new.keys())
                if k not in old or k not in new or old[k] != new[k]]
        if not keys:
            return None

    def show(values: dict[str, Any]) -> str:
        return ", ".join(f"{k} = {values[k]!r}" if k in values else f"no {k}" for k in keys)

    return f"saved with {show(old)}; this agent has {show(new)}"


def _origin_mismatch(saved: dict[str, Any] | None, current: dict[str, Any] | None
                     ) -> str | None:
    """Why a generator of origin `saved` is not this agent's (None: it is, or one is not
    known): another seed, or another stream (learner or robot) of the same seed."""
    if saved is None or current is None:
        return None
    if saved.get("seed") != current.get("seed"):
        return (f"saved with seed = {saved.get('seed')!r}; this agent has seed = "
                f"{current.get('seed')!r}")
    if saved.get("stream") != current.get("stream"):
        return (f"saved from the generator stream {saved.get('stream')!r} (learner, robot); "
                f"this agent's is {current.get('stream')!r}: a checkpoint of another robot "
                f"or learner")
    return None


def _layout_mismatch(checkpoint: Checkpoint, target: LearnerState) -> str | None:
    """Why the saved state cannot fill the target agent's (None: it can)."""
    saved = checkpoint.state
    scalars = _json(target.scalars)
    if saved.scalars.keys() != scalars.keys():
        return f"scalars {sorted(saved.scalars)}, expected {sorted(scalars)}"
    for name, value in scalars.items():
        if type(saved.scalars[name]) is not type(value):
            return f"scalar {name} = {saved.scalars[name]!r}, expected a {type(value).__name__}"
    for kind, have, want in (("array", saved.arrays, target.arrays),
                             ("list", saved.lists, target.lists)):
        if have.keys() != want.keys():
            return f"{kind}s {sorted(have)}, expected {sorted(want)}"
        for name, a in have.items():
            b = want[name]
            shape_ok = a.shape == b.shape if kind == "array" else (
                a.ndim == b.ndim and a.shape[1:] == b.shape[1:])
            if a.dtype != b.dtype or not shape_ok:
                return (f"{kind} {name} is {a.dtype} {a.shape}, expected {b.dtype} "
                        f"{b.shape if kind == 'array' else ('n', *b.shape[1:])}")
    return None


def restore(agent: Checkpointable, checkpoint: Checkpoint) -> None:
    """Put the checkpoint's learner, schedule position and generator state into `agent`.

    The agent must have been built with the same settings and a generator of the same
    origin (seed, learner, robot; it is usually a fresh one); it then stands at the
    checkpoint's safe point. Raises `CheckpointError` (and changes nothing) if the settings
    or the origin differ or the checkpoint does not fit the agent.
    """
    where = f"checkpoint {checkpoint.source}"
    mismatch = _settings_mismatch(checkpoint.settings, _json(agent.checkpoint_settings()))
    if mismatch:
        raise CheckpointError(f"{where}: {mismatch}; build the agent with the checkpoint's "
                              "settings, or start afresh")
    other = _origin_mismatch(checkpoint.origin, origin(agent.rng))
    if other:
        raise CheckpointError(f"{where}: {other}; start afresh, or resume with the "
                              "checkpoint's settings")
    layout = _layout_mismatch(checkpoint, LearnerState(*agent.checkpoint_state()))
    if layout:
        raise CheckpointError(f"{where}: {layout}")
    bit_generator = agent.rng.bit_generator
    name = type(bit_generator).__name__
    if checkpoint.rng.get("bit_generator") != name:
        raise CheckpointError(f"{where}: generator {checkpoint.rng.get('bit_generator')!r}, "
                              f"this agent's is {name!r}")
    try:
        type(bit_generator)().state = checkpoint.rng  # a scratch one: check before changing
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{where}: unusable generator state ({exc})") from None
    state = checkpoint.state
    try:
        agent.restore_state(dict(checkpoint.label), dict(state.scalars),
                            {k: v.copy() for k, v in state.arrays.items()},
                            {k: v.copy() for k, v in state.lists.items()})
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{where}: {exc}") from None
    bit_generator.state = checkpoint.rng


# --- the file -----------------------------------------------------------------------------------
def encode(checkpoint: Checkpoint) -> bytes:
    """The checkpoint as the bytes of an ``.npz`` file (see the module docstring)."""
    entries: dict[str, np.ndarray] = {}
    layout: dict[str, dict[str, Any]] = {"arrays": {}, "lists": {}}
    for kind, arrays in (("array", checkpoint.state.arrays), ("list", checkpoint.state.lists)):
        for name, a in arrays.items():
            if a.dtype.kind not in _KINDS:
                raise CheckpointError(f"{kind} {name} has dtype {a.dtype}: expected bool, "
                                      "integer or float (no pickled objects)")
            entries[f"{kind}/{name}"] = a
            layout[f"{kind}s"][name] = {"dtype": a.dtype.str, "shape": list(a.shape)}
    meta = {"format": FORMAT, "version": VERSION, "algorithm": checkpoint.algorithm,
            "settings": checkpoint.settings, "label": checkpoint.label, "rng": checkpoint.rng,
            "scalars": checkpoint.state.scalars, "reported": checkpoint.reported,
            "origin": checkpoint.origin, **layout}
    text = json.dumps(_plain(meta), sort_keys=True)
    entries["meta"] = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, allow_pickle=False, **entries)
    return buffer.getvalue()


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _read_entries(data: bytes, where: str) -> dict[str, np.ndarray]:
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array")
        with loaded:
            return {name: loaded[name] for name in loaded.files}
    except Exception as exc:  # any failure to parse is a damaged or foreign file
        raise CheckpointError(f"{where}: not a readable checkpoint ({_one_line(exc)}); "
                              "expected an .npz file written by save_checkpoint") from None


def _meta(entries: dict[str, np.ndarray], where: str) -> dict[str, Any]:
    raw = entries.get("meta")
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise CheckpointError(f"{where}: no meta entry; expected an .npz file written by "
                              "save_checkpoint")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except ValueError as exc:
        raise CheckpointError(f"{where}: unreadable meta entry ({_one_line(exc)})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise CheckpointError(f"{where}: format {found!r}, expected {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{where}: checkpoint format version {meta.get('version')!r}, "
                              f"expected {VERSION}; written by another version of the lab "
                              "(restore with that version, or start afresh)")
    expected = {"algorithm": str, "settings": dict, "label": dict, "rng": dict,
                "scalars": dict, "arrays": dict, "lists": dict, "reported": int}
    for key, kind in expected.items():
        if not isinstance(meta.get(key), kind):
            raise CheckpointError(f"{where}: meta.{key} = {meta.get(key)!r}, expected a "
                                  f"{kind.__name__}")
    return meta


def decode(data: bytes, source: str = "<memory>") -> Checkpoint:
    """The checkpoint in `data` (the bytes of a file from `encode`); `source` names it in
    errors. Raises `CheckpointError` (one line) for anything but an intact checkpoint."""
    where = f"checkpoint {source}"
    entries = _read_entries(data, where)
    meta = _meta(entries, where)
    state: dict[str, dict[str, np.ndarray]] = {"arrays": {}, "lists": {}}
    listed = {"meta"}
    for kind in ("array", "list"):
        for name, spec in meta[f"{kind}s"].items():
            entry = f"{kind}/{name}"
            listed.add(entry)
            a = entries.get(entry)
            if a is None:
                raise CheckpointError(f"{where}: {kind} {name} is missing")
            if not isinstance(spec, dict) or [a.dtype.str, list(a.shape)] != [
                    spec.get("dtype"), spec.get("shape")]:
                raise CheckpointError(f"{where}: {kind} {name} is {a.dtype.str} "
                                      f"{list(a.shape)}, the meta entry says {spec!r}")
            state[f"{kind}s"][name] = a
    extra = sorted(entries.keys() - listed)
    if extra:
        raise CheckpointError(f"{where}: entries {extra} are not in the meta entry")
    found = meta.get("origin")
    if found is not None and not (isinstance(found, dict) and set(found) == {"seed", "stream"}):
        raise CheckpointError(f"{where}: meta.origin = {found!r}, expected null or "
                              "{seed, stream}")
    label = meta["label"]
    if not all(isinstance(v, int) for v in label.values()):
        raise CheckpointError(f"{where}: meta.label = {label!r}, expected integers")
    return Checkpoint(meta["algorithm"], meta["settings"], label, meta["rng"],
                      LearnerState(meta["scalars"], state["arrays"], state["lists"]), source,
                      meta["reported"], found)


def save_checkpoint(agent: Checkpointable, path: str | os.PathLike[str]) -> Checkpoint:
    """Write the agent's checkpoint to `path` atomically; returns what was written.

    Raises `CheckpointError` if the agent is not at a safe point, `OSError` if the file
    cannot be written (an existing `path` is then left as it was).
    """
    checkpoint = dataclasses.replace(capture(agent), source=os.fspath(path))
    write_atomic(path, encode(checkpoint))
    return checkpoint


def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """The checkpoint in file `path`: `CheckpointError` if it is not an intact one, `OSError`
    if it cannot be read at all (e.g. missing)."""
    return decode(Path(path).read_bytes(), os.fspath(path))
