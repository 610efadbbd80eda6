"""The learner plug-in interface: what an on-board learner is, and how the lab finds one.

A learner drives one robot. The agent node feeds it the robot's scans, one per control step,
and sends back the wheel command it returns (`Learner.on_scan`); the learner marks where its
evaluations (or episodes) begin and end by the evaluation id it returns with each command (a
new id asks the world to re-pose the robot at random) and reports each finished one as an
`EvaluationResult`. That is all a learner must do. Optional, by offering the methods:

- exchange with the other robots (`Sharing`, as PSO shares its personal bests over
  `/pso/particle_<j>/best`: channel j is owned by one robot and heard by the others);
- checkpoints (`robot_agent.core.checkpoint.Checkpointable`), for `--resume` and restarts;
- being told of an interruption (`Interruptible`): the robot missed scans mid-evaluation
  (its agent was frozen or cut off, the world parked and re-posed its robot).

The agent checks what a learner returns before anything is sent (`output_problem`): a value
of the wrong type, NaN, inf or out of range ends the agent with `LearnerFailed` (exit code
4), as does an exception raised by the learner. Bests from other robots are checked before
they reach a learner (`best_problem`), by the node and by the monitor.

What a learner *declares* is one `LearnerSpec`, read by everything that runs or reads a run:
its settings class (every field a `--set KEY=VALUE`, a `./swarm run --agent-set` and a ROS
parameter of the agent node), how to build it, its schedule (`Learner.total_evaluations`),
how its runs are judged (`Scoring`: the final performance from its Evaluations, the learning
curve, how `bag rescore` recomputes them), how many exchange channels it uses, and, optionally,
its batched form on the batch engine (`LearnerSpec.batched`, a function of a `BatchJob`
returning `BatchedRuns`; without one the generic driver runs it there).

Learners are found through the Python entry-point group ``swarmlab.learners``: an entry point
names a `LearnerSpec` object (``name = "package.module:SPEC"``). The lab's own three (`pso`,
`qlearn-table`, `qlearn-nn`) are registered in our pyproject.toml like any other; a package of
yours registers in its own. `learners()` lists what is installed; `learner(name)` gives one or
raises `ConfigError` naming the choices. Pure: no ROS.

This is the one public module of the API; its parts live beside it by concern: the protocol
(`_protocol`), the boundary checks (`_checks`), the declaration (`_spec`) and the registry
(`_registry`). `./swarm learners --check NAME` (`robot_agent.core.check`) drives an
installed learner through all of it.
"""

from __future__ import annotations

from ._checks import LearnerFailed, best_limits, best_problem, output_problem
from ._protocol import (
    AgentContext,
    EvaluationResult,
    Interruptible,
    Learner,
    SharedBest,
    Sharing,
    StepOutput,
)
from ._registry import ENTRY_POINT_GROUP, broken_learners, learner, learners
from ._spec import (
    BatchedForm,
    BatchedRuns,
    BatchJob,
    FinalPerformance,
    FinalRule,
    LearnerSpec,
    Scoring,
    final_of_last_share,
    final_tests,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "AgentContext",
    "BatchJob",
    "BatchedForm",
    "BatchedRuns",
    "EvaluationResult",
    "FinalPerformance",
    "FinalRule",
    "Interruptible",
    "Learner",
    "LearnerFailed",
    "LearnerSpec",
    "Scoring",
    "SharedBest",
    "Sharing",
    "StepOutput",
    "best_limits",
    "best_problem",
    "broken_learners",
    "final_of_last_share",
    "final_tests",
    "learner",
    "learners",
    "output_problem",
]
