"""rclpy nodes of anc_suite."""
