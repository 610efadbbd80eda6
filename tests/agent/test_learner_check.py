"""The learner checker (`robot_agent.core.check`, `./swarm learners --check NAME...`): the
lab's learners and the example plug-ins pass it; learners broken on purpose each get the
violation lines their fault deserves, every one of them, and exit code 1."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robot_agent.core.check import check_learner, parameter_type_problem, random_scans
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    LearnerSpec,
    Scoring,
    StepOutput,
    learner,
)
from swarm_common.config import setting
from tests import boundary_learners

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


# --- a correct toy learner, and its broken variants ---------------------------------------------
@dataclass(frozen=True)
class ToySettings:
    evaluations: int = setting(4, "evaluations to run, one random wheel speed each")


class Toy:
    """Each evaluation: a settling step with a new id, then both wheels at one random speed."""

    def __init__(self, context: AgentContext, settings: Any) -> None:
        self.rng, self.steps = context.rng, context.evaluation_steps
        self.left = settings.evaluations
        self.total_evaluations = settings.evaluations
        self.done, self.k, self.evaluation = False, -1, 0
        self.speed, self.sum, self.start = 0.0, 0.0, 0

    def _next_id(self) -> int:
        return self.evaluation + 1

    def _speed(self) -> float:
        return float(self.rng.uniform(-1.0, 1.0))

    def _wheels(self) -> tuple[Any, Any]:
        return self.speed, self.speed

    def _result(self, r: EvaluationResult) -> EvaluationResult | None:
        return r

    def _count(self) -> None:
        self.left -= 1

    def on_scan(self, step: int, proximity: np.ndarray) -> Any:
        if self.k == -1:  # the settling step: a new id (a new pose)
            self.done = self.left == 0
            if not self.done:
                self._count()
                self.k, self.evaluation = 0, self._next_id()
                self.speed, self.sum, self.start = self._speed(), 0.0, step + 1
            return StepOutput(0.0, 0.0, self.evaluation)
        self.sum += abs(self.speed) * (1.0 - float(proximity.max()))
        self.k += 1
        out = StepOutput(*self._wheels(), self.evaluation)
        if self.k == self.steps:
            result = self._result(EvaluationResult(
                "candidate", self.evaluation - 1, -1, self.evaluation, self.sum / self.steps,
                abs(self.speed), 0.0, self.steps, self.start, step, np.array([self.speed])))
            if result is not None:
                out.finished.append(result)
            self.k = -1
        return out


class ToyCheckpointed(Toy):
    """Checkpoints before each settling step (robot_agent.core.checkpoint.Checkpointable)."""

    def at_safe_point(self) -> bool:
        return not self.done and self.k == -1

    def safe_point_label(self) -> dict[str, int]:
        return {"evaluation": self.evaluation}

    def last_reported(self) -> int:
        return self.evaluation

    def checkpoint_settings(self) -> dict[str, object]:
        return {"algorithm": "toy", "evaluations": self.total_evaluations, "steps": self.steps}

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray],
                                        dict[str, np.ndarray]]:
        return {"left": self.left, "evaluation": self.evaluation}, {}, {}

    def restore_state(self, label: dict[str, int], scalars: dict[str, Any],
                      arrays: dict[str, np.ndarray], lists: dict[str, np.ndarray]) -> None:
        self.left, self.evaluation = int(scalars["left"]), int(scalars["evaluation"])


class ForgetfulCheckpoint(ToyCheckpointed):
    """Its checkpoint leaves out the evaluations still to run: a restored one runs more."""

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray],
                                        dict[str, np.ndarray]]:
        return {"evaluation": self.evaluation}, {}, {}

    def restore_state(self, label: dict[str, int], scalars: dict[str, Any],
                      arrays: dict[str, np.ndarray], lists: dict[str, np.ndarray]) -> None:
        self.evaluation = int(scalars["evaluation"])


class HalfCheckpoint(Toy):
    """Offers some of the checkpoint methods only."""

    def at_safe_point(self) -> bool:
        return self.k == -1

    def checkpoint_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray],
                                        dict[str, np.ndarray]]:
        return {}, {}, {}


class NanCommand(Toy):
    def _wheels(self) -> tuple[Any, Any]:
        return (math.nan if self.evaluation == 2 and self.k == 3 else self.speed), self.speed


class StrCommand(Toy):
    def _wheels(self) -> tuple[Any, Any]:
        return self.speed, "fast"


class IdsBackwards(Toy):
    def _next_id(self) -> int:
        return 1 if self.evaluation == 2 else self.evaluation + 1


class NeverDone(Toy):
    def _count(self) -> None:
        pass  # the evaluations left never go down


class Unseeded(Toy):
    def _speed(self) -> float:
        return float(np.random.default_rng().uniform(-1.0, 1.0))  # OS entropy: not the seed's


class GlobalRandom(Toy):
    def _speed(self) -> float:
        return float(np.random.uniform(-1.0, 1.0))  # noqa: NPY002 - the fault on purpose


class NanFitness(Toy):
    def _result(self, r: EvaluationResult) -> EvaluationResult | None:
        return EvaluationResult(r.kind, r.iteration, r.particle, r.evaluation, math.nan,
                                r.f_v, r.f_i, r.steps, r.start_step, r.end_step, r.position)


class FloatSteps(Toy):
    def _result(self, r: EvaluationResult) -> EvaluationResult | None:
        return EvaluationResult(r.kind, r.iteration, r.particle, r.evaluation, r.fitness,
                                r.f_v, r.f_i, float(r.steps), r.start_step, r.end_step,  # type: ignore[arg-type]
                                r.position)


class LosesOne(Toy):
    def _result(self, r: EvaluationResult) -> EvaluationResult | None:
        return None if r.evaluation == 2 else r


class MiscountsTotal(Toy):
    def __init__(self, context: AgentContext, settings: Any) -> None:
        super().__init__(context, settings)
        self.total_evaluations = settings.evaluations + 1


class ManyEvaluations(Toy):
    def __init__(self, context: AgentContext, settings: Any) -> None:
        super().__init__(context, settings)
        self.total_evaluations = settings.evaluations - 1


@dataclass(frozen=True)
class OptionalSettings:
    evaluations: int = setting(4, "evaluations to run, one random wheel speed each")
    limit: float | None = setting(None, "a cap of the speed (None: no cap)")


def _spec(cls: type, settings: type = ToySettings, name: str = "toy") -> LearnerSpec:
    return LearnerSpec(name, "a toy learner (tests)", settings, cls)


SPECS = {name: _spec(cls, name=name) for name, cls in [
    ("toy", Toy), ("toy-checkpointed", ToyCheckpointed), ("forgetful-checkpoint",
                                                            ForgetfulCheckpoint),
    ("half-checkpoint", HalfCheckpoint), ("nan-command", NanCommand),
    ("str-command", StrCommand), ("ids-backwards", IdsBackwards), ("never-done", NeverDone),
    ("unseeded", Unseeded), ("global-random", GlobalRandom), ("nan-fitness", NanFitness),
    ("float-steps", FloatSteps), ("loses-one", LosesOne), ("miscounts-total", MiscountsTotal),
    ("many-evaluations", ManyEvaluations)]}
SPECS["optional-setting"] = _spec(Toy, OptionalSettings, "optional-setting")


# --- the lab's own and the examples pass ------------------------------------------------------
@pytest.mark.parametrize("name", ["pso", "qlearn-table", "qlearn-nn"])
def test_the_labs_learners_pass_with_their_checkpoints(name: str) -> None:
    report = check_learner(learner(name))
    assert report.ok, "\n".join(report.lines())
    first = report.lines()[0]
    assert first.startswith(f"{name}: ok (") and " evaluations, checks: " in first
    assert report.evaluations > 1 and report.steps > report.evaluations
    for check in ("determinism", "checkpoint round trip", "parameters", "settings_from",
                  "final", "channels", "batched form"):
        assert check in report.checks
    assert not any("checkpoint" in n for n in report.notes)


@pytest.mark.parametrize("cls", [Toy, ToyCheckpointed])
def test_a_correct_toy_passes(cls: type) -> None:
    report = check_learner(_spec(cls))
    assert report.ok, "\n".join(report.lines())
    assert (report.steps, report.evaluations) == (4 * 11 + 1, 4)
    assert ("checkpoint round trip" in report.checks) == (cls is ToyCheckpointed)
    if cls is Toy:  # no checkpoint methods: a note, not a violation
        assert any(line.startswith("toy: note: no checkpoint support")
                   for line in report.lines())


def test_the_readme_learner_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util
    import re

    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Bring your own learner"):]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None
    path = tmp_path / "readme_learner.py"  # a file: its settings' comments are their descriptions
    path.write_text(code.group(1))
    found = importlib.util.spec_from_file_location("readme_learner", path)
    assert found is not None and found.loader is not None
    module = importlib.util.module_from_spec(found)
    monkeypatch.setitem(sys.modules, "readme_learner", module)
    found.loader.exec_module(module)
    report = check_learner(module.SPEC)
    assert report.ok, "\n".join(report.lines())
    assert report.settings == {"evaluations": 6} and report.evaluations == 6


# --- broken learners: each fault, each line ------------------------------------------------------
BROKEN = {
    "nan-command": ["nan-command: non-finite command left: expected a finite number in "
                    "[-1, 1], found nan at step 14"],
    "str-command": ["str-command: command right: expected a float in [-1, 1], found a str "
                    "'fast' at step 1 (and 39 more times)"],
    "ids-backwards": ["ids-backwards: command evaluation ids: expected ids that never go back "
                      "(a new evaluation takes a larger id), found 1 after 2 at step 22",
                      "ids-backwards: reported evaluation ids: expected each id reported "
                      "once, found evaluation 1 reported again at step 32 (and 1 more time)"],
    "never-done": ["never-done: done: expected true within 1000 steps (total_evaluations 4 of "
                   "10 scored steps each, and their settling steps), found still false (never "
                   "finishes)",
                   "never-done: total_evaluations: expected at most 4 evaluations reported in "
                   "a run, found evaluation 5, number 5 at step 54"],
    "forgetful-checkpoint": ["forgetful-checkpoint: checkpoint of step 10: expected a "
                             "restored learner to answer as the original (a round trip), "
                             "found evaluation = 5 against 4 (restored against original) "
                             "at step 44"],
    "half-checkpoint": ["half-checkpoint: checkpoint: expected all of the Checkpointable "
                        "methods and rng (robot_agent.core.checkpoint), or none, found "
                        "at_safe_point, checkpoint_state but not safe_point_label, "
                        "last_reported, checkpoint_settings, restore_state"],
    "unseeded": ["unseeded: determinism: expected a second build with the same seed and scans "
                 "to answer alike (randomness only from context.rng), found left = "],
    "global-random": ["global-random: determinism: expected a second build",
                      "global-random: randomness: expected only context.rng (numpy's global "
                      "random state and the random module's untouched), found the global "
                      "state changed"],
    "nan-fitness": ["nan-fitness: non-finite fitness of an evaluation: expected a finite "
                    "number, found nan at step 10 (and 3 more times)",
                    "nan-fitness: final(the run's evaluations).values: expected a list of "
                    "finite numbers, found [nan]"],
    "float-steps": ["float-steps: EvaluationResult steps: expected an integer >= 0, found a "
                    "float 10.0 at step 10 (and 3 more times)"],
    "loses-one": ["loses-one: evaluation 2: expected an EvaluationResult for every id the "
                  "commands carried, found none by the end of the run (never finished)",
                  "loses-one: total_evaluations: expected the number of evaluations reported "
                  "in the whole run (3), found 4"],
    "miscounts-total": ["miscounts-total: total_evaluations: expected the number of "
                        "evaluations reported in the whole run (4), found 5"],
    "many-evaluations": ["many-evaluations: total_evaluations: expected at most 3 evaluations "
                         "reported in a run, found evaluation 4, number 4 at step 43"],
    "optional-setting": ["optional-setting: setting limit: expected a type that becomes a ROS "
                         "parameter (bool, int, float, str, a Literal of str, a tuple of one "
                         "of those), found float | None"],
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_learner_gets_its_violations(name: str) -> None:
    report = check_learner(SPECS[name])
    lines = report.lines()
    text = "\n".join(lines)
    assert not report.ok, text
    for expected in BROKEN[name]:
        assert any(line.startswith(expected) for line in lines), (expected, text)
    assert len(report.violations) == len(BROKEN[name]), text  # nothing else
    assert lines[len(report.violations)].startswith(f"{name}: {len(report.violations)} "
                                                    "violation")
    assert all(line.startswith(f"{name}: ") and "\n" not in line for line in lines)


@pytest.mark.parametrize("scoring, expected", [
    # An old-style spec (before Scoring) named its rescore mode where the Scoring goes.
    ("evaluation", "toy: scoring: expected a Scoring, found a str 'evaluation'"),
    (Scoring(curve="best"),  # type: ignore[arg-type]
     "toy: scoring.curve: expected one of 'mean', 'shared-best', found 'best'"),
    (Scoring(rescore="fitness"),  # type: ignore[arg-type]
     "toy: scoring.rescore: expected one of 'evaluation', 'reward', '', found 'fitness'"),
    (Scoring(learning_kinds=["candidate"]),  # type: ignore[arg-type]
     "toy: scoring.learning_kinds: expected a tuple of non-empty str, found a list"),
])
def test_a_bad_scoring_declaration_is_a_violation(scoring: Any, expected: str) -> None:
    spec = LearnerSpec("toy", "a toy learner (tests)", ToySettings, Toy, scoring=scoring)
    report = check_learner(spec)
    text = "\n".join(report.lines())
    assert not report.ok and any(line.startswith(expected) for line in report.lines()), text


@pytest.mark.parametrize("mode, expected", [
    ("nan", "non-finite command left: expected a finite number in [-1, 1], found nan at step "
            "3 (and "),
    ("str", "command right: expected a float in [-1, 1], found a str 'fast' at step 3"),
    ("tuple", "on_scan: expected a StepOutput, found a tuple (0.1, 0.1, 1) at step 3"),
    ("raise", "on_scan: expected no exception, found it raised ValueError: told to fail at "
              "scan 4 (the agent would stop; so does the check) at step 3"),
])
def test_the_boundary_learners_faults_are_all_reported(mode: str, expected: str) -> None:
    report = check_learner(boundary_learners.SPEC, settings={"mode": mode})
    lines = report.lines()
    assert any(line.startswith(f"bad-learner: {expected}") for line in lines), lines
    # Every fault, not just the first: its settings have no descriptions either, and (but
    # for the one that raises) it never finishes.
    assert any("setting mode: expected a description" in line for line in lines), lines
    assert any("setting good_steps: expected a description" in line for line in lines), lines
    assert any("(never finishes)" in line for line in lines) == (mode != "raise"), lines


@pytest.mark.parametrize("hint, ok", [
    (bool, True), (int, True), (float, True), (str, True), (tuple[float, ...], True),
    (tuple[str, ...], True), (Any, False), (list[float], False), (float | None, False),
    (dict[str, int], False), (tuple[int, str], False), (tuple, False), (np.ndarray, False)])
def test_parameter_types_are_those_ros_takes(hint: Any, ok: bool) -> None:
    assert (parameter_type_problem(hint) is None) is ok


def test_literals_of_str_only() -> None:
    from typing import Literal

    assert parameter_type_problem(Literal["a", "b"]) is None
    assert parameter_type_problem(Literal[1, 2]) == "a Literal of int, int"


def test_the_scans_are_the_worlds() -> None:
    scans = random_scans(3)
    all_ = np.array([scans(k) for k in range(2000)])
    assert all_.shape == (2000, 9) and all_.dtype == np.float64
    assert ((all_ >= 0.0) & (all_ <= 1.0)).all()
    assert np.array_equal(all_, all_.astype(np.float32))  # float32, as ProximityScan
    assert 0.4 < (all_ == 0.0).mean() < 0.6 and (all_ == 1.0).any()
    assert np.array_equal(random_scans(3)(1999), all_[1999])  # seeded


# --- the command: exit codes -------------------------------------------------------------------
def _installed(folder: Path, entries: dict[str, str]) -> dict[str, str]:
    """An environment in which `entries` (name -> "module:SPEC") are installed learners: a
    dist-info of their entry points in `folder`, on PYTHONPATH with the examples' sources
    (nothing is built or written into them)."""
    info = folder / "check_learners-0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: check-learners\n"
                                   "Version: 0.0\n")
    (info / "entry_points.txt").write_text(
        "[swarmlab.learners]\n" + "".join(f"{n} = {v}\n" for n, v in entries.items()))
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    path = [str(folder), str(EXAMPLES / "cma_es"), str(EXAMPLES / "gym_xnes"), str(ROOT)]
    env["PYTHONPATH"] = os.pathsep.join([*path, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _check(env: dict[str, str], *names: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarmlab", "learners", "--check", *names],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")
            if "__pycache__" not in p.parts}


def test_the_examples_pass_as_installed_and_their_source_stays_clean(tmp_path: Path) -> None:
    before = _tree(EXAMPLES)
    env = _installed(tmp_path, {"cma-es": "swarmlab_cma_es:SPEC",
                                "gym-xnes": "swarmlab_gym_xnes:SPEC"})
    out = _check(env, "cma-es", "gym-xnes")
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    for name in ("cma-es", "gym-xnes"):
        assert any(line.startswith(f"{name}: ok (") and "determinism" in line
                   for line in lines), lines
        assert f"{name}: note: no checkpoint support" in out.stdout
    assert _tree(EXAMPLES) == before


def test_violations_exit_1_and_an_unknown_learner_2(tmp_path: Path) -> None:
    env = _installed(tmp_path, {
        "bad-learner": "tests.boundary_learners:SPEC",
        "unseeded": "tests.agent.test_learner_check:UNSEEDED",
        "toy": "tests.agent.test_learner_check:TOY",
        "gone": "tests.no_such_module:SPEC"})
    out = _check(env, "toy", "bad-learner", "unseeded", "gone")
    assert out.returncode == 1, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("toy: ok (")
    assert "bad-learner: non-finite command left: expected a finite number in [-1, 1], " \
           "found nan at step 3" in out.stdout
    assert any(line.startswith("unseeded: determinism: expected") for line in lines)
    assert any(line.startswith("gone: the plug-in: expected it to load as a LearnerSpec, "
                               "found tests.no_such_module:SPEC: ModuleNotFoundError")
               for line in lines), lines
    out = _check(env, "toy", "no-such-learner")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.splitlines() == [
        "swarm learners --check no-such-learner: not installed (installed: bad-learner, "
        "pso, qlearn-nn, qlearn-table, toy, unseeded)"]


UNSEEDED = SPECS["unseeded"]
TOY = SPECS["toy"]
