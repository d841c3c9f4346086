"""Placeholder until the node suite lands (issue 4)."""
import sys

from anc_suite._unimplemented import not_implemented


def main(argv=None):
    sys.exit(not_implemented('plant'))
