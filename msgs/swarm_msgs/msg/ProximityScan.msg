# World -> agent i, once per control step: what robot i's nine IR sensors see.
# header.stamp: simulated time of the scan; header.frame_id: "robot_<i>".
std_msgs/Header header
# Robot index, 0-based.
uint32 robot
# Control step index k (0 at world start); the agent answers with the same k.
uint64 step
# Nine linearised, normalised proximities in [0, 1] (1 touching, 0 at >= 10 cm),
# in the Khepera III order ds0..ds8 (ds0 left-back 129.2 deg ... ds8 back 180 deg).
float32[9] proximity
