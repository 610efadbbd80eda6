# Agent i: one per finished PSO evaluation or Q-learning episode.
# header.stamp: simulated time at the end of the evaluation.
std_msgs/Header header
# Robot index, 0-based.
uint32 robot
# Algorithm: "pso", "qlearn-table" or "qlearn-nn".
string algorithm
# What was evaluated: "candidate" (a particle's new position), "reevaluation" (its
# personal best again), "final" (the swarm's best, in the final tests) or "episode".
string kind
# Evaluation / episode id: the value carried by the WheelSpeeds of this evaluation.
uint64 evaluation
# PSO iteration (0-based); for Q-learning the episode index.
uint32 iteration
# PSO particle index; -1 when not applicable.
int32 particle
# Fitness f = f_v * (1 - f_i) of this evaluation (Eq. 1); for Q-learning the mean reward.
float64 fitness
# Mean of |v_l + v_r| / 2 over the evaluation (Eq. 2).
float64 f_v
# Mean of the most active normalised proximity over the evaluation (Eq. 3).
float64 f_i
# Number of control steps in the evaluation.
uint32 steps
# The first and last control step k scored (inclusive): the scans answered with the
# evaluated commands (Q-learning judges the action of step k on scan k + 1). In a lockstep
# run last_step - first_step + 1 == steps.
uint64 first_step
uint64 last_step
# Simulated times of the scans of first_step and last_step (the world's stamps).
builtin_interfaces/Time start
builtin_interfaces/Time end
# The controller that was evaluated (20 Braitenberg weights); empty for Q-learning.
float64[] position
