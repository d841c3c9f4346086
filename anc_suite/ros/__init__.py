"""The rclpy runtime under the nodes: parameters, sample intake and publishing, the runner,
DDS set-up and the in-process node graph."""
