"""Unit tests of the pure learning cores in robot_agent.core."""
