"""The ROS 2 nodes: thin wrappers of parameters, topics and calls into the core."""
