"""The world: a walled arena of Khepera III robots (pure core in `world`, ROS node in `node`)."""
