"""xNES of a linear policy, written against the Gymnasium API, as a learner plug-in of the lab.

The learner (`search.PolicySearch`) is a Gymnasium agent: it is built from an environment's
`gymnasium.spaces` and learns from ``reset()`` and ``step()``'s ``(observation, reward,
terminated, truncated, info)`` alone; its optimiser is xNES from the `cmaes` package (a
well-kept, numpy-only library; no GPU). It runs three ways, the same code each time:

- on a robot, over ROS: the agent node feeds its scans to `onboard.OnboardLearner`, which
  plays the environment's episode contract from them (`./swarm run --algorithm gym-xnes`);
- on any Gymnasium environment: ``search.train(gymnasium.make("swarmlab/ObstacleAvoidance-v0"),
  search)``, also with ``backend="ros"`` (the world server process in lockstep);
- on the batch engine, batched: `batched.run_batched` trains one search per robot and run on
  one vector environment (``gymnasium.make_vec``; with several robots per arena, every robot of
  every arena a sub-environment), one engine call per step. The spec declares it
  (``LearnerSpec.batched``), so `./swarm repro leaderboard` uses it instead of the generic
  driver.

Schedule per robot: `generations` x `population` candidate episodes, then
`final_evaluations` episodes of the search's mean (kind "final": the final performance, their
mean reward). The defaults, 25 x 12 = 300 learning episodes and 40 tests, are the paper's PSO
budget per robot with 4 robots (and the CMA-ES example's). Fitness: an episode's mean reward,
the Q-learners' measure, so `./swarm bag rescore` re-scores it as theirs
(``Scoring(rescore="reward")``).
No exchange between robots, no checkpoints.
"""

from __future__ import annotations

from robot_agent.core.learner import AgentContext, LearnerSpec, Scoring, final_tests
from swarmlab_gym_xnes.onboard import OnboardLearner, task_spaces
from swarmlab_gym_xnes.policy import LinearPolicy
from swarmlab_gym_xnes.search import Episode, PolicySearch, XnesSettings, train, train_vector

__all__ = ["SPEC", "Episode", "LinearPolicy", "OnboardLearner", "PolicySearch", "XnesSettings",
           "task_spaces", "train", "train_vector"]


def _build(context: AgentContext, settings: XnesSettings) -> OnboardLearner:
    observation_space, action_space = task_spaces()
    search = PolicySearch(observation_space, action_space, settings, context.rng)
    return OnboardLearner(search, context.evaluation_steps)


SPEC = LearnerSpec(
    name="gym-xnes",
    summary="xNES (the cmaes package) of a linear tanh policy, a Gymnasium learner on each "
            "robot; batched on the vector environment (example plug-in)",
    settings=XnesSettings, build=_build,
    scoring=Scoring(final=final_tests("each robot's search mean"), curve="mean",
                    rescore="reward", learning_kinds=("candidate",)),
    batched="swarmlab_gym_xnes.batched:run_batched")
