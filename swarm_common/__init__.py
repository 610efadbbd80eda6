"""Pure helpers shared by every layer: configuration records and seeded generators (no ROS)."""
