"""Stable-Baselines3's PPO and SAC as learner plug-ins of the lab: `sb3-ppo` and `sb3-sac`.

SB3 takes the lab's environment as it stands (``make_vec_env("swarmlab/ObstacleAvoidance-v0",
n_envs=8)``, ``PPO("MlpPolicy", env).learn(...)``: the tests run that). These two learners put
an SB3 model on each robot, the same code three ways:

- on a robot, over ROS: the agent node feeds its scans to the gym_xnes example's Gymnasium
  adapter (`swarmlab_gym_xnes.onboard.OnboardLearner`), which plays the environment's episode
  contract to an `onboard.Sb3Agent`; SB3's own ``learn()`` runs against it in a thread
  (``./swarm run --algorithm sb3-ppo``, in the sb3 venv); with ``load=MODEL.zip`` and
  ``episodes=0`` a robot runs a trained policy as it is;
- on any Gymnasium environment: ``Sb3Agent`` is a Gymnasium agent, and SB3 itself is the
  plain ``model.learn(env)``;
- on the batch engine, batched: `batched.run_batched` feeds every robot's agent of every run
  from one vector environment, one engine call per step (``LearnerSpec.batched``: what
  `./swarm repro leaderboard` runs).

Schedule per robot (`algorithms`): `episodes` learning episodes, then `final_evaluations` test
episodes of the learnt policy (kind "final", the final performance: their mean reward). The
defaults, 300 + 40 episodes of 20 s, are the paper's PSO budget per robot with 4 robots.
Fitness: an episode's mean reward (``Scoring(rescore="reward")``), as the Q-learners'. No exchange
between robots, no checkpoints.

Needs torch and stable-baselines3 (the sb3 venv: examples/sb3/make_venv.sh) and the gym_xnes
example (its adapter) beside it.
"""

from __future__ import annotations

from swarmlab_gym_xnes.onboard import OnboardLearner

from robot_agent.core.learner import AgentContext, LearnerSpec, Scoring, final_tests
from swarmlab_sb3.algorithms import PpoSettings, Randomness, SacSettings, make_model
from swarmlab_sb3.onboard import BridgeEnv, Sb3Agent

__all__ = ["PPO_SPEC", "SAC_SPEC", "BridgeEnv", "PpoSettings", "Randomness", "SacSettings",
           "Sb3Agent", "make_model"]


def _build(context: AgentContext, settings: PpoSettings | SacSettings) -> OnboardLearner:
    agent = Sb3Agent(settings, context.evaluation_steps, context.rng, context.robot)
    return OnboardLearner(agent, context.evaluation_steps)  # type: ignore[arg-type]


def _spec(name: str, what: str, settings: type) -> LearnerSpec:
    return LearnerSpec(
        name=name, summary=f"Stable-Baselines3 {what} on each robot, through the Gymnasium "
                           "adapter; batched on the vector environment (example plug-in)",
        settings=settings, build=_build,
        scoring=Scoring(final=final_tests("each robot's learnt policy"), curve="mean",
                        rescore="reward", learning_kinds=("episode",)),
        batched="swarmlab_sb3.batched:run_batched")


PPO_SPEC = _spec("sb3-ppo", "PPO", PpoSettings)
SAC_SPEC = _spec("sb3-sac", "SAC", SacSettings)
