"""`quadgw check-config FILE`: the start-up checks of `quadgw run`, without the bus."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_subparser(sub: Any) -> None:
    """Register the `check-config` subcommand."""
    p = sub.add_parser(
        "check-config",
        description="Run every check `quadgw run` makes before it opens the bus: read and "
                    "validate FILE, load the route map (a relative path is read beside FILE) "
                    "and check the trace target. Prints 'OK: FILE' and exits 0, or one line "
                    "naming the file, the key and what was expected, and exits 2. "
                    "--print-default prints the packaged configuration, with its comments, "
                    "to start a file from.")
    p.add_argument("file", metavar="FILE", nargs="?", help="YAML configuration file")
    p.add_argument("--print-default", action="store_true",
                   help="print the packaged default configuration and exit")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.config import DEFAULT_CONFIG
    from gateway.preflight import preflight

    if args.print_default:
        sys.stdout.write(DEFAULT_CONFIG.read_text(encoding="utf-8"))
        return 0
    if args.file is None:
        print("quadgw check-config: give FILE (or --print-default)", file=sys.stderr)
        return 2
    preflight(args.file)
    print(f"OK: {args.file}")
    return 0
