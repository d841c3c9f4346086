"""rclpy nodes of anc_suite (SPEC §4)."""
