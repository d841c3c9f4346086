"""anc_suite: ROS 2 nodes and tools (layers 3 and 4) over the anc_control / anc_plants cores."""
