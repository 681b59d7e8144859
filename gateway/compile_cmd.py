"""`quadgw compile`: build the configured NMPC once, so that the C compile (a minute or
two the first time) happens at install time, not while the daemon starts."""

from __future__ import annotations

import argparse
import time
from typing import Any


def add_subparser(sub: Any) -> None:
    """Register the `compile` subcommand."""
    p = sub.add_parser(
        "compile",
        description="Generate and compile the NMPC of the configuration to C and cache it "
                    "(controller.nmpc.cache_dir, default the user cache folder), as `quadgw "
                    "run` would at start-up; a no-op when the cache holds it. For install "
                    "steps and the systemd unit's ExecStartPre.")
    p.add_argument("--config", metavar="FILE", help="YAML configuration (default: packaged)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.assemble import make_controller
    from gateway.common.casadi_build import compiler, default_cache_dir
    from gateway.common.codec import Codec
    from gateway.config import load_config

    cfg = load_config(args.config)
    nmpc = cfg.controller.nmpc
    if cfg.controller.kind != "nmpc":
        print(f"nothing to compile: controller.kind is {cfg.controller.kind}")
        return 0
    if not nmpc.compile or compiler() is None:
        why = "controller.nmpc.compile is false" if not nmpc.compile else "no C compiler found"
        print(f"nothing to compile: {why}; the NMPC runs interpreted (slower)")
        return 0
    period = Codec().table.by_name["GW_TorqueCorrection"].period_s
    t0 = time.monotonic()
    make_controller(cfg, period)
    cache = nmpc.cache_dir or default_cache_dir()
    print(f"NMPC ready: compiled functions in {cache} ({time.monotonic() - t0:.1f} s)")
    return 0
