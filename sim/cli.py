"""`quadgw plant`: run the virtual plant as its own CAN node in (scaled) real time."""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from types import FrameType
from typing import Any

_LOG = logging.getLogger("quadgw.plant")


def add_subparser(subparsers: Any) -> None:
    """Register the `plant` subcommand."""
    from sim.scenario import list_scenarios

    p = subparsers.add_parser(
        "plant",
        description="Simulate the quadricycle behind the bus: the VCU torque request, the "
                    "inverter (which adds the gateway's torque correction while it is fresh, "
                    "valid and active), wheel-speed, suspension-travel, IMU and RTK-GPS "
                    "frames, on wall-clock deadlines. Simulated time = wall time / "
                    "--time-scale. Stops at the end of the scenario (or --duration), or on "
                    "SIGTERM / SIGINT (exit 0).",
        epilog="Scenarios: " + ", ".join(list_scenarios()) + ", or a YAML file of the same "
               "schema (see sim/scenarios/). Example: quadgw plant --scenario zebra-bump "
               "--interface socketcan --channel vcan0 --loop")
    p.add_argument("--scenario", default="zebra-bump", metavar="NAME|FILE",
                   help="named scenario or scenario YAML file (default: %(default)s)")
    p.add_argument("--interface", default="socketcan", choices=("socketcan", "virtual"),
                   help="python-can interface (default: %(default)s)")
    p.add_argument("--channel", default="vcan0",
                   help="CAN channel, e.g. vcan0, can0, or a virtual channel name "
                        "(default: %(default)s)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="S",
                   help="stretch every period and the simulated clock by S: 2 runs at half "
                        "speed, 0.5 at double speed (default: %(default)s)")
    p.add_argument("--plant-params", metavar="FILE",
                   help="plant parameter YAML (default: the shipped sim/plant_default.yaml)")
    p.add_argument("--preset", metavar="NAME",
                   help="shipped plant preset instead of --plant-params: quadricycle (the "
                        "default file), or the paper's SUV layouts suv-in-wheel, "
                        "suv-4-on-board, suv-2-on-board (Table 1), which the bus plant does "
                        "not drive (one rear motor on the bus): they run in `quadgw study "
                        "paper-step`")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default: 0)")
    p.add_argument("--duration", type=float, metavar="SECONDS",
                   help="simulated seconds to run (default: the scenario's duration; "
                        "with --loop: until stopped)")
    p.add_argument("--loop", action="store_true",
                   help="restart the scenario at its end (alive counters continue)")
    p.add_argument("--write-route", metavar="CSV",
                   help="write the scenario's surveyed route map (the gateway's route.map) "
                        "to CSV and exit")
    p.add_argument("--log-level", default="info",
                   choices=("debug", "info", "warning", "error"), help="log level")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of `quadgw plant`; returns the exit code."""
    import can

    from gateway.common import log
    from gateway.common.schema import ConfigError
    from sim.params import load_params, load_preset
    from sim.realtime import run_realtime
    from sim.scenario import load_scenario

    log.setup(args.log_level)
    if not args.time_scale > 0.0:
        raise ConfigError("--time-scale", "", "a positive number", args.time_scale)
    if args.duration is not None and not args.duration > 0.0:
        raise ConfigError("--duration", "", "a positive number of seconds", args.duration)
    if args.preset is not None and args.plant_params is not None:
        raise ConfigError("--preset", "", "either --preset or --plant-params, not both")
    params = load_preset(args.preset) if args.preset else load_params(args.plant_params)
    if params.drivetrain.layout != "rear-central":
        raise ConfigError(args.preset or args.plant_params, "drivetrain.layout",
                          "'rear-central' for the CAN plant (SUV layouts run offline in "
                          "`quadgw study paper-step`)", params.drivetrain.layout)
    scenario = load_scenario(args.scenario)
    if args.write_route:
        scenario.route.save(args.write_route)
        print(f"route map of {scenario.name}: {args.write_route}")
        return 0
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel)
    except (can.CanError, OSError) as exc:
        _LOG.error(log.kv("cannot open the bus", interface=args.interface,
                          channel=args.channel, error=str(exc)))
        return 1
    try:
        _LOG.info(log.kv("plant running", scenario=scenario.name, interface=args.interface,
                         channel=args.channel, time_scale=args.time_scale, seed=args.seed,
                         loop=args.loop))
        stats = run_realtime(params, scenario, bus, seed=args.seed, time_scale=args.time_scale,
                             duration=args.duration, loop=args.loop, stop=stop)
        _LOG.info(log.kv("plant stopped", laps=stats.laps, sim_s=stats.sim_s,
                         wall_s=stats.wall_s, frames=stats.frames_sent,
                         send_errors=stats.send_errors, late_steps=stats.late_steps,
                         max_lag_ms=stats.max_lag_s * 1e3))
    finally:
        bus.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
