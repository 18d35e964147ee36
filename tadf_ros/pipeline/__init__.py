"""From input frames to estimates without ROS: decoded frames, synchronisation, the
deformation session."""
