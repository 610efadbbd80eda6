"""The learners on the batch engine: thousands of arenas stepped at once, no ROS.

- `pso_batch`, `q_batch`: the paper's PSO and Q-learners batched over runs and robots, on
  `stacked.StackedWorlds` (the batch engine's worlds of many runs side by side);
- `rows`, `tasks`: the paper's Table IV rows as runnable protocols (their settings, seeds,
  blocks of runs and records) and a task of a row run on the engines;
- `generic`: any installed learner, without a batched form, run instance by instance;
- `forms`: the built-in learners' batched forms (`LearnerSpec.batched`): their rows.

A pure core like `sim_server.world` and `robot_agent.core`, which it builds on: the
experiments (`swarmlab.repro`: Table IV, the ablation, the leaderboard) run these, and a
learner's spec may name its batched form here without naming the layer above.
"""
