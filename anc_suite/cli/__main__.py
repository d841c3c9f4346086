"""``python -m anc_suite.cli``: the ``anc`` command."""
import sys

from anc_suite.cli import main

sys.exit(main())
