"""The start-up checks of `quadgw run`, shared with `quadgw check-config`.

`preflight` reads and validates the configuration, applies the command-line overrides and
checks every input the daemon needs before it touches the bus: the route map (readable,
the right columns; not needed by the passive controller) and the trace target (a
supported extension, size rotation only where python-can rotates, a writable folder).
`quadgw check-config FILE` runs exactly this and stops; `quadgw run` runs it, then opens
the bus, then builds the controller. Every failure is one `ConfigError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from gateway.common.route import RouteMap
from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig, load_config
from gateway.trace import TraceError, check_trace_target


@dataclass(frozen=True)
class Overrides:
    """Command-line values that replace configuration keys (None: keep the file's)."""

    interface: str | None = None
    channel: str | None = None
    route: str | None = None
    time_scale: float | None = None
    trace: str | None = None


@dataclass(frozen=True)
class Prepared:
    """What start-up has checked: the configuration, its source, the route map (if any)."""

    cfg: GatewayConfig
    source: str
    route: RouteMap | None


def preflight(path: str | None, overrides: Overrides | None = None) -> Prepared:
    """Every check `quadgw run` makes before it opens the bus; raises ConfigError."""
    o = overrides or Overrides()
    cfg = load_config(path)
    source = path or "default config"
    cfg = replace(
        cfg,
        bus=replace(cfg.bus, interface=o.interface or cfg.bus.interface,
                    channel=o.channel or cfg.bus.channel),
        loop=replace(cfg.loop, time_scale=o.time_scale or cfg.loop.time_scale),
        route=replace(cfg.route, map=o.route or cfg.route.map),
        logging=replace(cfg.logging, trace=o.trace or cfg.logging.trace))
    if not 0.01 <= cfg.loop.time_scale <= 1000:
        raise ConfigError("--time-scale", "loop.time_scale", "a value in [0.01, 1000]",
                          cfg.loop.time_scale)
    route = load_route(cfg, source)
    check_trace(cfg, source)
    return Prepared(cfg, source, route)


def load_route(cfg: GatewayConfig, source: str) -> RouteMap | None:
    """The route map named in the config; None for the passive controller without one."""
    if cfg.route.map is None:
        if cfg.controller.kind == "passive":
            return None
        raise ConfigError(source, "route.map",
                          "a route map CSV file (the NMPC's preview needs one on the bus; "
                          "write one with `quadgw plant --write-route FILE`. The lockstep "
                          "tools, `quadgw demo`, `sweep`, `tune`, `bench` and `study "
                          "robustness`, take each scenario's own route and run this file as "
                          "it is)")
    try:
        return RouteMap.load(cfg.route.map)
    except (OSError, ValueError) as exc:
        raise ConfigError(source, "route.map", f"a readable route map ({exc})") from exc


def check_trace(cfg: GatewayConfig, source: str) -> None:
    """The trace file can be written as configured (format, rotation, folder)."""
    trace = cfg.logging.trace
    if not trace:
        return
    try:
        check_trace_target(trace, cfg.logging.trace_max_bytes)
    except TraceError as exc:
        raise ConfigError(source, "logging.trace",
                          f"a trace file that can be written ({exc})") from exc
    folder = Path(trace).parent
    if not folder.is_dir():
        raise ConfigError(source, "logging.trace",
                          f"a file in an existing folder ({folder} does not exist)", trace)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(source, "logging.trace",
                          f"a file in a writable folder ({folder} is not writable)", trace)
    if Path(trace).exists() and not os.access(trace, os.W_OK):
        raise ConfigError(source, "logging.trace", "a writable file (it is read-only)", trace)
