# Agent i -> world: the wheel command that answers scan `step`.
# header.stamp: simulated time of the scan being answered.
std_msgs/Header header
# Robot index, 0-based.
uint32 robot
# The step index of the ProximityScan this command answers.
uint64 step
# Normalised wheel speeds in [-1, 1] (times the motor's maximum velocity).
float32 left
float32 right
# Evaluation (PSO) or episode (Q-learning) id. A value different from the previous
# command's asks the world to randomise this robot's pose before applying the command.
uint64 evaluation
