# The first message of every bag: what run this is.
std_msgs/Header header
# Unique run id (e.g. "20261213-073600-pso-4r-s7").
string run_id
# The run's seed; every random generator of the run derives from it.
uint64 seed
# Algorithm ("pso", "qlearn-table", "qlearn-nn") and number of robots.
string algorithm
uint32 robots
# The full configuration of the run as YAML text.
string config_yaml
# The git commit of the code that ran ("unknown" outside a git checkout).
string git_commit
# Versions of the software, as YAML text (python, numpy, pybullet, rclpy, ...).
string versions_yaml
