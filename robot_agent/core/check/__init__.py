"""Check a learner plug-in against the protocol, as Gymnasium's `check_env` checks an env.

`check_learner(spec)` builds the learner from its `LearnerSpec` as the agent does (its default
settings, shortened where the settings allow: `SHORTER`; an `AgentContext` of robot 0 of 1
whose `rng` is `swarm_common.rng.generator(seed, "agent.<name>", 0)`, as `robot_agent.configure`
makes it), drives it with seeded random scans of the world's shape and range (nine
proximities in [0, 1], float32 as `ProximityScan` carries them, most of them 0: nothing
within 10 cm) through a whole short run, step 0, 1, 2, ... as a world in lockstep sends them,
and reports every violation it finds, each once (with the first step and how often), one line
each naming the learner, what was expected and what was found (`CheckReport.lines`):

- the protocol: `done`, `total_evaluations`, `on_scan`; nothing raised;
- each answer: a `StepOutput` whose wheel speeds are finite numbers in [-1, 1] and whose
  evaluation id is an integer >= 0 that never goes back; `finished` a list of
  `EvaluationResult`s of the right types, finite fitness (and f_v, f_i, position), steps
  within the commands that carried its id, each id reported once, in increasing order, and
  only ids that commands carried; `share` `SharedBest`s of the channels it owns;
  whatever `output_problem` (the agent's own check) would refuse;
- the schedule: `done` within a generous bound of steps (else "never finishes"), every id
  the commands carried finished, `total_evaluations` constant and equal to the number
  reported, standing still (0, 0, no results) once done, and `done` staying true;
- determinism: a second build with the same seed, fed the same scans, answers bit for bit
  alike (unseeded randomness, e.g. `np.random.default_rng()`, fails it); numpy's global
  random state and the `random` module's are left as they were;
- checkpoints (`robot_agent.core.checkpoint`): a learner with all of the `Checkpointable`
  methods is checkpointed at a safe point mid-run (through the file format: `encode`,
  `decode`), restored into a fresh build, and fed the same scans: it must answer as the
  original did from there on; a learner with none of them gets a note (it cannot be
  resumed or restarted), one with some of them a violation;
- its settings: a frozen dataclass whose defaults build, every field of a type that becomes
  a ROS parameter with a description (`swarm_common.params.field_specs`), a default of that
  type, and no name of the agent's own settings; `settings_from` of the defaults' mapping
  (also through JSON, as a run records them) gives the defaults back;
- the rest of the spec: its name, its `Scoring` (curve, rescore mode, learning kinds, and
  `final`: a `FinalPerformance` of finite values, not partial, from the run's
  evaluations), `channels` (an int >= 0; a `Sharing` learner's channels within it) and its
  batched form, if declared (it loads).

Inside by part: `_report` (the report, findings, constants, scans), `_declarations` (the
settings and the spec), `_compare` (two runs answer by answer), `_run` (the run itself).

Parameter types: `swarm_ros.parameters` maps annotations to ROS parameter types, but it
imports rclpy (and this pure core may import no ROS package), so the check replicates only
its type check here: bool, int, float, str, a `Literal` of strings, a tuple of one of bool,
int, float, str (`tuple[float, ...]`): what `_parameter_type` there accepts.

`./swarm learners --check NAME...` runs it on installed learners (`swarmlab.learners`).
Pure: no ROS.
"""

from __future__ import annotations

from ._declarations import parameter_type_problem
from ._report import CHECKPOINT_METHODS, EVALUATION_STEPS, SHORTER, CheckReport, random_scans
from ._run import check_learner

__all__ = [
    "CHECKPOINT_METHODS",
    "EVALUATION_STEPS",
    "SHORTER",
    "CheckReport",
    "check_learner",
    "parameter_type_problem",
    "random_scans",
]
