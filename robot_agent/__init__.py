"""The robot agent: pure learning cores in `robot_agent.core`, the thin ROS node around them."""
