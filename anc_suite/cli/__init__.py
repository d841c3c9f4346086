"""The ``anc`` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds a parser
whose ``func(args) -> int`` runs it. Errors a user can cause print one line and exit non-zero.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> module providing ``register(subparsers)``
SUBCOMMANDS = {
    'run': 'anc_suite.cli.ros',
    'param': 'anc_suite.cli.ros',
    'topic': 'anc_suite.cli.graph',
    'node': 'anc_suite.cli.graph',
    'bag': 'anc_suite.bag.analysis',
    'study': 'anc_suite.study',
    'bench': 'anc_bench',
    'docs': 'anc_suite.docs',
    'up': 'anc_suite.cli.up',
    'view': 'anc_suite.cli.view',
    'security': 'anc_suite.cli.security',
}


class CliError(Exception):
    """A user-facing error: printed as ``anc: <message>`` with exit status 2 (or ``.code``)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='anc', description='anc_suite: run nodes, set parameters, '
                                     'analyse bags, run the study and the benchmarks, write the '
                                     'parameter docs')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    seen = set()
    for module in SUBCOMMANDS.values():
        if module in seen:
            continue
        seen.add(module)
        importlib.import_module(module).register(sub)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # `anc run <exe> --ros-args ...` passes everything after the executable through untouched
    if argv[:1] == ['run']:
        args = parser.parse_args(argv[:2])
        args.rest = argv[2:]
    else:
        args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f'anc: {exc}', file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:          # `anc param list plant | head`: the reader has gone
        _quiet_stdout()
        return 0
    except OSError as exc:           # a file the user named: unreadable, not writable, …
        name = f' {exc.filename}' if exc.filename else ''
        print(f'anc:{name}: {exc.strerror or exc}', file=sys.stderr)
        return 1


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush into a closed pipe
    does not print a second error."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass

