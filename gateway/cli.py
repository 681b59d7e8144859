"""`quadgw`: one console script, one subcommand per capability.

Each capability module exposes `add_subparser(subparsers)` (the cantools style), so that
`quadgw --help` lists exactly what exists. Heavy imports happen inside the handlers.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from gateway.schema import ConfigError

# Modules contributing subcommands, in the order `--help` lists them.
_SUBCOMMAND_MODULES = (
    "gateway.daemon",
    "sim.cli",
    "gateway.demo",
    "gateway.bound",
    "gateway.analyze",
    "gateway.logcmd",
    "gateway.bench",
    "gateway.check_config",
    "gateway.tune",
    "gateway.sweep",
    "gateway.paper_study",
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="quadgw",
        description="CAN-bus comfort gateway for an electric quadricycle: a road-preview NMPC "
                    "that damps bump-induced longitudinal acceleration through the motor "
                    "torque, a virtual CAN plant to test it without hardware, and tools to "
                    "record and analyse the CAN traces.",
        epilog="Run `quadgw COMMAND --help` for the options of a command.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _SUBCOMMAND_MODULES:
        module = importlib.import_module(name)
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 for configuration errors)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"quadgw: config error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
