"""The ``anc`` command line (SPEC §7)."""
import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='anc', description='anc_suite command line')
    parser.add_argument('command', choices=['run', 'param', 'bag', 'study', 'bench'])
    args, _rest = parser.parse_known_args(argv)
    print(f'anc {args.command}: not implemented yet', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
