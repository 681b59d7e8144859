"""`quadgw check-config FILE`: validate a configuration file the way start-up does."""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(sub: Any) -> None:
    """Register the `check-config` subcommand."""
    p = sub.add_parser(
        "check-config",
        description="Read and validate FILE exactly as `quadgw run` does at start-up. Prints "
                    "'OK: FILE' and exits 0, or one line naming the file, the key and what was "
                    "expected, and exits 2.")
    p.add_argument("file", metavar="FILE", help="YAML configuration file")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.config import load_config

    load_config(args.file)
    print(f"OK: {args.file}")
    return 0
