"""rclpy plumbing shared by the nodes: parameters, QoS, diagnostics, workers, drop counting."""
