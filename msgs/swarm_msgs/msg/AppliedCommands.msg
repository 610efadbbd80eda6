# World -> recorder: the wheel speeds the world applied to every robot at one step, whoever
# sent them (only while some node subscribes). What the robots did, as opposed to what the
# agents sent (/robot_<i>/wheels): a bag holding both can show where they differ.
# header.stamp: simulated time of the step whose scans the commands answer.
std_msgs/Header header
# The step index k: these speeds drive the world from step k to k + 1.
uint64 step
# Normalised left and right speeds applied, robot after robot.
float32[] left
float32[] right
# The evaluation id the world took for each robot with its command (0: none this step).
uint64[] evaluation
# Where each robot's speeds came from.
uint8 SOURCE_COMMAND=0
uint8 SOURCE_MISSED=1
uint8 SOURCE_LOST=2
uint8[] source
