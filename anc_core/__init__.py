"""Ground floor of anc_suite: modules that import nothing of the suite's own packages."""
