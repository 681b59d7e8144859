"""`quadgw`: one console script, one subcommand per capability.

Each capability module exposes `add_subparser(subparsers)` (the cantools style). The table
below names every command, its module and its one-line help, so `quadgw --help` lists them
all without importing any: a command's module is imported only when that command runs, so
`quadgw run` never loads the plant or the offline tools, and a tool that fails to import
cannot stop the daemon from starting.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib import metadata
from typing import Any

from gateway.common import log as glog
from gateway.common import mf4
from gateway.common.schema import ConfigError

# (command, module, one-line help), in the order `--help` lists them.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "gateway.daemon",
     "run the gateway daemon on a CAN bus (the program that runs in the car)"),
    ("check-config", "gateway.check_config",
     "check a gateway configuration as `run` does at start-up, or print the default"),
    ("compile", "gateway.compile_cmd",
     "compile the configured NMPC to C ahead of the first run (install step)"),
    ("plant", "sim.cli", "run the virtual quadricycle plant on a CAN bus"),
    ("demo", "gateway.tools.demo",
     "closed-loop demo: passive vs NMPC vs the bounds (lockstep)"),
    ("bound", "gateway.tools.bound_cmd",
     "the best any correction could do, within the actuator's and the gateway's limits"),
    ("analyze", "gateway.tools.analyze_cmd",
     "comfort KPIs of one trace, or of a passive and a controlled trace"),
    ("survey", "gateway.tools.survey",
     "build the route map from recorded passive laps (path and road heights)"),
    ("log", "gateway.tools.logcmd", "record every CAN frame of a channel to a trace file"),
    ("identify", "gateway.tools.identify",
     "powertrain pure delay and lag from the torque traffic of CAN traces"),
    ("bench", "gateway.tools.bench", "speed figures: solver, sim, latency"),
    ("tune", "gateway.tools.tune",
     "brute-force NMPC weight tuning (paper eq 49) in parallel or on Dask"),
    ("sweep", "gateway.tools.sweep",
     "sensitivity of the KPI reductions to plant parameters (paper Section 5)"),
    ("study", "gateway.tools.study",
     "offline research studies against the paper (the SUV of Table 1)"),
)
_HELP = {name: text for name, _, text in COMMANDS}


class _Subparsers:
    """The subparsers action as a command module sees it: the table supplies the help."""

    def __init__(self, action: Any) -> None:
        self._action = action

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        kwargs.setdefault("help", _HELP[name])
        parser: argparse.ArgumentParser = self._action.add_parser(name, **kwargs)
        return parser


def version() -> str:
    """The installed package's version, or 'unknown' when run from a bare checkout."""
    try:
        return metadata.version("quadgw")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; only `command`'s module is imported, the rest are placeholders."""
    parser = argparse.ArgumentParser(
        prog="quadgw",
        description="CAN-bus comfort gateway for an electric quadricycle: a road-preview NMPC "
                    "that damps bump-induced longitudinal acceleration through the motor "
                    "torque, a virtual CAN plant to test it without hardware, and tools to "
                    "record and analyse the CAN traces.",
        epilog="Run `quadgw COMMAND --help` for the options of a command.")
    parser.add_argument("--version", action="version", version=f"quadgw {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module, text in COMMANDS:
        if name == command:
            importlib.import_module(module).add_subparser(_Subparsers(sub))
        else:
            sub.add_parser(name, help=text, add_help=False)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The first positional argument, if it names a command."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in _HELP else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 for configuration errors)."""
    mf4.defer()  # python-can without MF4 until a trace needs it (start-up time)
    args_in = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(args_in)
    try:
        parser = build_parser(command)
    except ImportError as exc:
        print(f"quadgw: the command '{command}' cannot start: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(args_in)
    glog.on_progress(lambda text: print(f"quadgw: {text}", file=sys.stderr, flush=True))
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"quadgw: {exc.kind}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output that cannot be written, a file that vanished
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"quadgw {command}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
