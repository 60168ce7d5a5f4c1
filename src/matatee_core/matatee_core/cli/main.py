"""`matatee`: the project's command line (no ROS needed). A thin dispatcher: each subcommand
lives in its own module with HELP, configure(parser) and run(args) -> exit status, and is
registered here with one line.

    matatee evaluate BAG [--relocalize paper|team|ls] ...
    matatee bag info BAG | matatee bag repair BAG
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# name -> module. Add a subcommand with one line here.
SUBCOMMANDS = {
    'evaluate': 'matatee_core.cli.evaluate',
    'bag': 'matatee_core.cli.bag',
    'calibrate': 'matatee_core.cli.calibrate',
}


class CommandError(Exception):
    """A subcommand's clear, expected failure: printed without a traceback."""


def _expected_errors():
    errors = [CommandError, ValueError, OSError]
    try:
        from matatee_core.config import ConfigError

        errors.append(ConfigError)
    except ImportError:
        pass
    return tuple(errors)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='matatee', description='MA-TEE offline tools: bags, evaluation, calibration, demo.'
    )
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print('\nmatatee: interrupted', file=sys.stderr)
        return 130
    except _expected_errors() as exc:
        if os.environ.get('MATATEE_DEBUG'):
            raise
        print(f'matatee {args.command}: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
