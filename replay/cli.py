"""The ``flexbearing`` command line: one entry point, one sub-command per job.

Each sub-command lives in its own module and registers itself through ``add_subcommand(subparsers)``;
its handler returns the process exit code. Errors the user can fix (bad files, bad arguments) print one
line on stderr and exit with code 2; a load the bearing cannot carry exits with code 3.
"""

from __future__ import annotations

import argparse
import logging
import sys

from flexbearing import __version__


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every sub-command registered."""
    from .commands import (_cli_bench, _cli_calibrate, _cli_compare, _cli_consistency, _cli_demo, _cli_inspect,
                           _cli_observability, _cli_replay, _cli_ring, _cli_simulate, _cli_solve, _log_cli)

    parser = argparse.ArgumentParser(
        prog="flexbearing",
        description="Model-based wheel-bearing load monitoring: bearing model, FE study, strain "
        "logs, UKF/MHE replay, recordings.",
    )
    parser.add_argument("--version", action="version", version=f"flexbearing {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in (_cli_demo, _cli_solve, _cli_ring, _cli_simulate, _cli_observability, _log_cli, _cli_replay,
                   _cli_calibrate, _cli_compare, _cli_inspect, _cli_bench, _cli_consistency):
        module.add_subcommand(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    from flexbearing.model import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="flexbearing: %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(args.handler(args) or 0)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"flexbearing {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
