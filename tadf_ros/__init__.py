"""TADF: Tracking-Aware Deformation Field for live soft-tissue deformation (ROS-free core)."""
