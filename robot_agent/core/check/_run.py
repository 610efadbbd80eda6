"""The check's run of a learner, with its determinism and checkpoint replays (part of
`robot_agent.core.check`)."""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from robot_agent.core.checkpoint import Checkpoint, capture, decode, encode, restore
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    LearnerSpec,
    StepOutput,
    best_limits,
    best_problem,
    output_problem,
)
from swarm_common.rng import generator

from ._compare import Signature, _Driver, _replay, _signature
from ._declarations import (
    _check_channels,
    _check_declarations,
    _check_final,
    _check_settings,
    _shortened,
)
from ._report import (
    AFTER_DONE,
    CHECKPOINT_METHODS,
    EVALUATION_STEPS,
    MAX_BOUND,
    MIN_BOUND,
    ROBOT,
    ROBOTS,
    SEED,
    CheckReport,
    _a,
    _Findings,
    _is_int,
    _is_number,
    _short,
    _why,
    random_scans,
)


# --- the run --------------------------------------------------------------------------------------
class _Run:
    """The checks of one learner's answers, step by step."""

    def __init__(self, found: _Findings, owned: set[int] | None, dimension: int | None,
                 total: int | None) -> None:
        self.found, self.owned, self.dimension, self.total = found, owned, dimension, total
        self.last_id: int | None = None  # the last command's evaluation id
        self.first_step: dict[int, int] = {}  # command id -> first step that carried it
        self.reported: list[EvaluationResult] = []
        self.reported_ids: set[int] = set()
        self.last_reported: int | None = None

    def check(self, out: Any, step: int) -> None:
        found = self.found
        before = found.added
        if type(out) is not StepOutput:
            found.add("output.type", "on_scan", "a StepOutput", _a(out), step)
            return
        for name in ("left", "right"):
            v = getattr(out, name)
            if not _is_number(v):
                found.add(f"command.{name}.type", f"command {name}",
                          "a float in [-1, 1]", _a(v), step)
            elif not math.isfinite(float(v)):
                found.add(f"command.{name}.finite", f"non-finite command {name}",
                          "a finite number in [-1, 1]", _short(v), step)
            elif not -1.0 <= float(v) <= 1.0:
                found.add(f"command.{name}.range", f"command {name}",
                          "a number in [-1, 1]", _short(v), step)
        evaluation = out.evaluation
        if not _is_int(evaluation) or evaluation < 0:
            found.add("command.evaluation", "command evaluation", "an integer >= 0",
                      _a(evaluation), step)
        else:
            evaluation = int(evaluation)
            if self.last_id is not None and evaluation < self.last_id:
                found.add("ids.commands", "command evaluation ids",
                          "ids that never go back (a new evaluation takes a larger id)",
                          f"{evaluation} after {self.last_id}", step)
            self.first_step.setdefault(evaluation, step)
            self.last_id = evaluation
        if not isinstance(out.finished, list):
            found.add("finished.type", "finished", "a list of EvaluationResult",
                      _a(out.finished), step)
        else:
            for r in out.finished:
                self._result(r, step)
        if not isinstance(out.share, list):
            found.add("share.type", "share", "a list of SharedBest", _a(out.share), step)
        else:
            for best in out.share:
                problem = best_problem(best, self.owned, self.dimension)
                if problem is not None:
                    found.add(f"share.{problem.split(' ', 1)[0]}", "share",
                              "SharedBests of the channels it owns (owned_channels()), "
                              "finite, of its dimension", problem, step)
        if found.added == before:  # the agent's own check, in case it refuses more than these
            problem = output_problem(out, self.owned, self.dimension)
            if problem is not None:
                found.add(f"agent.{problem.split(' ', 1)[0]}", "the agent's output_problem",
                          "no problem", problem, step)

    def _result(self, r: Any, step: int) -> None:
        found = self.found
        if type(r) is not EvaluationResult:
            found.add("result.type", "finished", "EvaluationResult records", _a(r), step)
            return
        if not isinstance(r.kind, str) or not r.kind:
            found.add("result.kind", "EvaluationResult kind", "a non-empty str", _a(r.kind), step)
        for name in ("iteration", "particle", "evaluation", "steps", "start_step", "end_step"):
            v = getattr(r, name)
            low = -1 if name == "particle" else 0
            if not _is_int(v) or v < low:
                found.add(f"result.{name}", f"EvaluationResult {name}",
                          f"an integer >= {low}", _a(v), step)
        for name in ("fitness", "f_v", "f_i"):
            v = getattr(r, name)
            if not _is_number(v):
                found.add(f"result.{name}.type", f"EvaluationResult {name}", "a float", _a(v),
                          step)
            elif not math.isfinite(float(v)):
                found.add(f"result.{name}.finite", f"non-finite {name} of an evaluation",
                          "a finite number", _short(v), step)
        p = r.position
        if not isinstance(p, np.ndarray) or p.ndim != 1 or p.dtype.kind not in "fiu":
            found.add("result.position", "EvaluationResult position",
                      "a 1-D array of numbers (empty if none)", _a(p), step)
        elif not np.isfinite(p).all():
            found.add("result.position.finite", "EvaluationResult position",
                      "finite numbers", "non-finite values", step)
        if not _is_int(r.evaluation):
            return
        e = int(r.evaluation)
        if e in self.reported_ids:
            found.add("ids.repeat", "reported evaluation ids", "each id reported once",
                      f"evaluation {e} reported again", step)
        elif self.last_reported is not None and e < self.last_reported:
            found.add("ids.results", "reported evaluation ids", "increasing ids",
                      f"{e} after {self.last_reported}", step)
        if e not in self.first_step:
            found.add("ids.unknown", f"evaluation {e}",
                      "the id of an evaluation the commands carried", "no command carried it",
                      step)
        elif all(_is_int(getattr(r, n)) for n in ("steps", "start_step", "end_step")):
            first = self.first_step[e]
            if not first <= r.start_step <= r.end_step <= step:
                found.add("result.span", f"evaluation {e} start_step and end_step",
                          f"{first} <= start_step <= end_step <= {step} (the steps of its "
                          f"commands, up to the step that reports it)",
                          f"{r.start_step} and {r.end_step}", step)
            elif r.steps > r.end_step - r.start_step + 1:
                found.add("result.steps", f"evaluation {e} steps",
                          f"at most end_step - start_step + 1 = "
                          f"{r.end_step - r.start_step + 1}", f"{r.steps}", step)
        self.reported_ids.add(e)
        if self.total is not None and len(self.reported) == self.total:
            found.add("total_evaluations.more", "total_evaluations",
                      f"at most {self.total} evaluations reported in a run",
                      f"evaluation {e}, number {len(self.reported) + 1}", step)
        self.last_reported = e if self.last_reported is None else max(e, self.last_reported)
        self.reported.append(r)


def _build(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int) -> Any:
    rng = generator(seed, f"agent.{spec.name}", ROBOT)
    return spec.build(AgentContext(ROBOT, ROBOTS, seed, evaluation_steps, rng), settings)


def _global_random_state() -> tuple[Any, ...]:
    state: Any = np.random.get_state()  # noqa: NPY002 - the legacy global state, to compare
    return (state[0], bytes(np.asarray(state[1]).tobytes()), *state[2:], random.getstate())


def check_learner(spec: LearnerSpec, *, seed: int = SEED,
                  evaluation_steps: int = EVALUATION_STEPS,
                  settings: Mapping[str, Any] | None = None, max_steps: int | None = None,
                  load_batched: bool = True) -> CheckReport:
    """Check the learner `spec` (see the module docstring): every violation found.

    `settings`: the settings to change for the run (None: `SHORTER`'s, where they apply);
    `max_steps`: the bound of the run (None: four times the steps its `total_evaluations`
    take, at least `MIN_BOUND`, at most `MAX_BOUND`); `load_batched`: import its batched
    form, if it names one, to see that it loads.
    """
    name = spec.name if isinstance(spec.name, str) else repr(spec.name)
    report = CheckReport(name)
    found = _Findings()
    checks = ["spec"]
    _check_declarations(spec, found, load_batched)
    defaults = _check_settings(spec, found)
    checks += ["parameters", "settings_from"]
    if defaults is not None:
        try:
            run_settings, report.settings = _shortened(spec, defaults, settings)
        except Exception as exc:
            found.add("settings.run", f"settings with {dict(settings or {})}",
                      "settings the learner takes", f"they raised {_why(exc)}")
        else:
            checks += _check_run(spec, run_settings, seed, evaluation_steps, max_steps,
                                 found, report)
    report.violations = found.lines()
    report.checks = checks
    if report.settings or defaults is not None:
        changed = ", ".join(f"{k}={v!r}" for k, v in report.settings.items())
        report.notes.insert(0, f"run with evaluation_steps={evaluation_steps}"
                               f"{', ' + changed if changed else ''} (robot {ROBOT} of "
                               f"{ROBOTS}, seed {seed})")
    return report


def _check_run(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
               max_steps: int | None, found: _Findings, report: CheckReport) -> list[str]:
    """Drive the learner through a whole run; the checks it made."""
    randomness = _global_random_state()
    try:
        learner = _build(spec, settings, seed, evaluation_steps)
    except Exception as exc:
        found.add("build", "build(context, settings)", "a learner", f"it raised {_why(exc)}")
        return []
    missing = [m for m in ("done", "total_evaluations", "on_scan") if not hasattr(learner, m)]
    if missing or not callable(getattr(learner, "on_scan", None)):
        found.add("protocol", "the learner", "done, total_evaluations and on_scan(step, "
                  "proximity) (robot_agent.core.learner.Learner)",
                  f"a {type(learner).__name__} without "
                  f"{', '.join(missing) or 'a callable on_scan'}")
        return []
    checks = ["protocol", "commands", "evaluations", "ids", "schedule", "total_evaluations",
              "stands still when done"]
    driver = _Driver(learner)
    try:
        total = learner.total_evaluations
    except Exception as exc:
        found.add("total_evaluations", "total_evaluations", "an int >= 0",
                  f"it raised {_why(exc)}")
        total = None
    if total is not None and (not _is_int(total) or total < 0):
        found.add("total_evaluations", "total_evaluations", "an int >= 0", _a(total))
        total = None
    if max_steps is None:
        expected = None if total is None else int(total) * (evaluation_steps + 2) + 10
        max_steps = MAX_BOUND if expected is None else min(MAX_BOUND, max(MIN_BOUND,
                                                                          4 * expected))
    limits = getattr(learner, "best_limits", None)
    try:
        dimension = (dict(limits()) if callable(limits)
                     else best_limits(settings)).get("dimension")
    except Exception:
        dimension = None
    owned: set[int] | None = None
    if driver.sharing:
        try:
            owned = set(learner.owned_channels())
        except Exception:
            owned = None
    run = _Run(found, owned, dimension if _is_int(dimension) else None,
               None if total is None else int(total))
    scans = random_scans(seed)
    has = [m for m in CHECKPOINT_METHODS if callable(getattr(learner, m, None))]
    full = len(has) == len(CHECKPOINT_METHODS) and hasattr(learner, "rng")
    checkpointing = full
    if has and not full:
        lack = [m for m in CHECKPOINT_METHODS if m not in has] + (
            [] if hasattr(learner, "rng") else ["rng"])
        found.add("checkpoint.methods", "checkpoint",
                  "all of the Checkpointable methods and rng (robot_agent.core.checkpoint), "
                  "or none", f"{', '.join(has)} but not {', '.join(lack)}")
    elif not has:
        report.notes.append("no checkpoint support (none of the Checkpointable methods of "
                            "robot_agent.core.checkpoint): --resume and --max-restarts "
                            "cannot restart it")
    threshold = max(1, int(total) // 3) if total else 1
    early: tuple[int, Checkpoint] | None = None  # (step, checkpoint) after the first result
    middle: tuple[int, Checkpoint] | None = None  # after a third of the results
    safe_seen = False
    recorded: list[Signature] = []
    step, done_at, after_done, failed = 0, None, 0, False
    while step < max_steps:
        try:
            out = driver.answer(step, scans(step))
            done = learner.done
        except Exception as exc:
            found.add("raised", "on_scan", "no exception", f"it raised {_why(exc)} (the agent "
                      "would stop; so does the check)", step)
            failed = True
            break
        recorded.append(_signature(out, done))
        if done_at is None:
            run.check(out, step)
        elif type(out) is not StepOutput or out.left != 0 or out.right != 0 or (
                out.finished != [] or out.share != [] or out.evaluation != run.last_id):
            found.add("after_done", "after done", "standing still: (0.0, 0.0), the last "
                      "id, nothing finished or shared", _short(out), step)
        if not isinstance(done, (bool, np.bool_)):
            found.add("done.type", "done", "a bool", _a(done), step)
        if done_at is not None and not done:
            found.add("done.back", "done", "to stay true once true", "false again", step)
        try:
            now = learner.total_evaluations
        except Exception as exc:
            now = f"raised {_why(exc)}"
        if total is not None and now != total:
            found.add("total_evaluations.change", "total_evaluations",
                      f"the same all run ({total} at the start)", _short(now), step)
        if checkpointing and done_at is None and middle is None:
            try:
                safe = learner.at_safe_point()
            except Exception as exc:
                found.add("checkpoint.safe", "at_safe_point()", "a bool",
                          f"it raised {_why(exc)}", step)
                checkpointing = False
                safe = False
            if not isinstance(safe, (bool, np.bool_)):
                found.add("checkpoint.safe", "at_safe_point()", "a bool", _a(safe), step)
                checkpointing = False
            elif safe and not done:
                safe_seen = True
                n = len(run.reported)
                if n >= 1 and (early is None or n >= threshold):
                    taken = _take_checkpoint(learner, run, step, found)
                    if taken is None:
                        checkpointing = False
                    elif n >= threshold:
                        middle = (step, taken)
                    else:
                        early = (step, taken)
        step += 1
        if done_at is not None:
            after_done += 1
            if after_done >= AFTER_DONE:
                break
        elif done:
            done_at = step
    report.steps = done_at if done_at is not None else step
    report.evaluations = len(run.reported)
    if not failed and done_at is None:
        found.add("never_done", "done", f"true within {max_steps} steps (total_evaluations "
                  f"{total} of {evaluation_steps} scored steps each, and their settling steps)",
                  "still false (never finishes)")
    if not failed:
        unfinished = sorted(e for e in run.first_step
                            if e != 0 and e not in run.reported_ids
                            and (done_at is not None or e != run.last_id))
        if unfinished:
            more = f" (and {len(unfinished) - 5} more)" if len(unfinished) > 5 else ""
            found.add("never_finished", f"evaluation{'s' if len(unfinished) > 1 else ''} "
                      f"{', '.join(map(str, unfinished[:5]))}{more}",
                      "an EvaluationResult for every id the commands carried",
                      "none by the end of the run (never finished)")
    if done_at is not None and total is not None and len(run.reported) < total:
        found.add("total_evaluations.count", "total_evaluations",
                  f"the number of evaluations reported in the whole run ({len(run.reported)})",
                  f"{total}")
    if _global_random_state() != randomness:
        found.add("randomness.global", "randomness", "only context.rng (numpy's global random "
                  "state and the random module's untouched)", "the global state changed")
    checks += ["determinism", "randomness"]
    _check_determinism(spec, settings, seed, evaluation_steps, scans, recorded, found)
    if full:
        chosen = middle or early
        if chosen is not None:
            checks.append("checkpoint round trip")
            at, checkpoint = chosen
            _check_restore(spec, settings, seed, evaluation_steps, scans, recorded, at,
                           checkpoint, found)
        elif "checkpoint.safe" not in found and "checkpoint.take" not in found:
            if safe_seen:
                report.notes.append("checkpoint round trip not tested: at_safe_point() was "
                                    "true only before the first evaluation was reported")
            elif done_at is not None:
                found.add("checkpoint.never_safe", "at_safe_point()",
                          "true at some step of a whole run (else it is never checkpointed)",
                          "never true")
    checks += ["final", "channels"]
    if done_at is not None:
        _check_final(spec, settings, run.reported, total, found)
    _check_channels(spec, settings, learner, driver.sharing, found)
    kinds = {r.kind for r in run.reported}
    learning = getattr(spec.scoring, "learning_kinds", ())
    unseen = [k for k in learning if k not in kinds] if isinstance(learning, tuple) else []
    if unseen and done_at is not None:
        report.notes.append(f"learning kind(s) {', '.join(unseen)} (scoring.learning_kinds) "
                            f"were never reported in this run")
    if spec.batched is not None:
        checks.append("batched form")
    return checks


def _take_checkpoint(learner: Any, run: _Run, step: int,
                     found: _Findings) -> Checkpoint | None:
    """The learner's checkpoint now, through the file format (None: it failed, said)."""
    try:
        checkpoint = decode(encode(capture(learner)), "<check>")
    except Exception as exc:
        found.add("checkpoint.take", "checkpoint at a safe point",
                  "capture, encode and decode to work", f"they raised {_why(exc)}", step)
        return None
    if run.last_reported is not None and checkpoint.reported != run.last_reported:
        found.add("checkpoint.reported", "last_reported() at a safe point",
                  f"the id of the last evaluation reported ({run.last_reported})",
                  _short(checkpoint.reported), step)
    return checkpoint


def _check_determinism(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
                       scans: Callable[[int], np.ndarray], recorded: Sequence[Signature],
                       found: _Findings) -> None:
    try:
        twin = _build(spec, settings, seed, evaluation_steps)
    except Exception as exc:
        found.add("determinism", "determinism", "a second build with the same seed",
                  f"it raised {_why(exc)}")
        return
    differs = _replay(twin, scans, 0, recorded)
    if differs is not None:
        step, how = differs
        found.add("determinism", "determinism", "a second build with the same seed and scans "
                  "to answer alike (randomness only from context.rng)",
                  f"{how} (the second build against the first)", step)


def _check_restore(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
                   scans: Callable[[int], np.ndarray], recorded: Sequence[Signature],
                   at: int, checkpoint: Checkpoint, found: _Findings) -> None:
    try:
        fresh = _build(spec, settings, seed, evaluation_steps)
        restore(fresh, checkpoint)
    except Exception as exc:
        found.add("checkpoint.restore", "checkpoint", "its restore into a fresh build to work",
                  f"it raised {_why(exc)}", at)
        return
    differs = _replay(fresh, scans, at + 1, recorded[at + 1:])
    if differs is not None:
        step, how = differs
        found.add("checkpoint.round_trip", f"checkpoint of step {at}",
                  "a restored learner to answer as the original (a round trip)",
                  f"{how} (restored against original)", step)
