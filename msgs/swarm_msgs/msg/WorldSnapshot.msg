# World -> viewers: the arena at one step, at most `snapshot_rate` times a wall second and
# only while some node subscribes (the live view reads this instead of every step's poses
# and scans). header.stamp: simulated time of the step.
std_msgs/Header header
# The step index k of the scans it holds.
uint64 step
# x, y, heading of each robot (m, m, rad), robot after robot: 3 values each.
float64[] poses
# The normalised proximities of each robot's scan of this step: 9 values each.
float32[] proximity
