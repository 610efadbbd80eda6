# The agent that owns particle j -> agents owning its ring neighbours j-1 and j+1.
# header.stamp: simulated time when this personal best was (re)scored.
std_msgs/Header header
# Particle index j, 0-based, in [0, particles).
uint32 particle
# PSO iteration after which this is the personal best (0-based).
uint32 iteration
# The personal best position: the 20 Braitenberg weights w0..w19.
float64[] position
# Its aggregated fitness: the mean of all evaluations of this position so far.
float64 fitness
# How many evaluations that mean is over.
uint32 evaluations
