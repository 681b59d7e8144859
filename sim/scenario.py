"""Scenarios: road, surveyed route map, driver torque and ComfortEnable over time.

A scenario is a YAML file (the named ones ship in `sim/scenarios/`, any other is given by
path) read into `ScenarioSpec` and built into a `Scenario`: the plant's road profile per
track, the surveyed `RouteMap` the gateway uses for localisation and preview (a straight
route along `route.heading_deg` from a fixed base point), and the driver: a list of phases,
each holding a motor torque (reached after `ramp_s`) until a time, a speed or a station is
reached. `event_start_m` / `event_end_m` bound the KPI window as a range of the reference
point's station (the centre of gravity, which the GPS position refers to).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gateway.common.route import RouteMap, straight_route
from gateway.common.schema import (
    ConfigError,
    load_dataclass,
    read_yaml,
    rng,
    shipped_names,
    shipped_or_file,
)
from sim import road as roads
from sim.road import RoadProfile

SCENARIO_DIR = Path(__file__).with_name("scenarios")
KMH = 1.0 / 3.6


@dataclass(frozen=True)
class RoadSpec:
    """The road under the wheels; the keys a `kind` does not use are ignored."""

    kind: str = field(default="flat",
                      metadata={"choices": ("flat", "bump", "step", "iso8608", "csv")})
    start_m: float = field(default=50.0, metadata=rng(0.0, None))
    height_m: float = field(default=0.03, metadata=rng(-0.3, 0.3))
    length_m: float = field(default=0.25, metadata=rng(0.001, 100.0))
    ramp_m: float = field(default=0.075, metadata=rng(0.0005, 50.0))
    sides: str = field(default="both", metadata={"choices": ("both", "left", "right")})
    offset_m: float = field(default=0.0, metadata=rng(-100.0, 100.0))
    iso_class: str = field(default="A", metadata={"choices": tuple("ABCDEFGH")})
    seed: int = field(default=1, metadata=rng(0, None))
    n_min_cycles_m: float = field(default=0.02, metadata=rng(1e-4, 100.0))
    n_max_cycles_m: float = field(default=5.0, metadata=rng(1e-4, 100.0))
    waviness: float = field(default=2.0, metadata=rng(0.5, 4.0))
    coherence_decay: float = field(default=2.0, metadata=rng(0.0, 1e6))
    track_m: float = field(default=1.09, metadata=rng(0.1, 5.0))
    fade_in_m: float = field(default=5.0, metadata=rng(0.0, 1000.0))
    csv: str | None = None
    spacing_m: float = field(default=0.005, metadata=rng(1e-4, 0.1))


@dataclass(frozen=True)
class RouteSpec:
    """The surveyed route: geometry, base point, survey resolution and error.

    `kind` straight: along `heading_deg`; curve: `straight_m` along `heading_deg`, an arc
    of `radius_m` through `angle_deg` (positive turns left), then straight to the end.
    """

    kind: str = field(default="straight", metadata={"choices": ("straight", "curve")})
    straight_m: float = field(default=30.0, metadata=rng(0.0, 5000.0))
    radius_m: float = field(default=40.0, metadata=rng(5.0, 10000.0))
    angle_deg: float = field(default=60.0, metadata=rng(-180.0, 180.0))
    heading_deg: float = field(default=0.0, metadata=rng(0.0, 360.0))
    base_lat_deg: float = field(default=51.2431, metadata=rng(-89.0, 89.0))
    base_lon_deg: float = field(default=-0.5895, metadata=rng(-180.0, 180.0))
    origin_east_m: float = field(default=0.0, metadata=rng(-5000.0, 5000.0))
    origin_north_m: float = field(default=0.0, metadata=rng(-5000.0, 5000.0))
    length_m: float = field(default=200.0, metadata=rng(1.0, 5000.0))
    survey_spacing_m: float = field(default=0.02, metadata=rng(1e-3, 10.0))
    survey_noise_m: float = field(default=0.0, metadata=rng(0.0, 0.1))
    survey_seed: int = field(default=2, metadata=rng(0, None))


@dataclass(frozen=True)
class DriverPhase:
    """Motor torque request held until the first end condition given is met."""

    torque_nm: float = field(metadata=rng(-60.0, 60.0))
    ramp_s: float = field(default=0.0, metadata=rng(0.0, 60.0))
    until_time_s: float | None = field(default=None, metadata=rng(0.0, None))
    until_speed_kmh: float | None = field(default=None, metadata=rng(0.0, 200.0))
    until_station_m: float | None = None
    comfort_enable: bool = True


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario file."""

    name: str
    duration_s: float = field(metadata=rng(0.01, 86400.0))
    event_start_m: float
    event_end_m: float
    driver: tuple[DriverPhase, ...]
    description: str = ""
    initial_speed_kmh: float = field(default=0.0, metadata=rng(0.0, 150.0))
    start_station_m: float = field(default=10.0, metadata=rng(0.0, None))
    road: RoadSpec = field(default_factory=RoadSpec)
    route: RouteSpec = field(default_factory=RouteSpec)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A built scenario: spec, the plant's road and the surveyed route map."""

    spec: ScenarioSpec
    road: RoadProfile
    route: RouteMap
    source: str

    @property
    def name(self) -> str:
        """Scenario name."""
        return self.spec.name

    @property
    def duration_s(self) -> float:
        """Simulated duration."""
        return self.spec.duration_s

    @property
    def initial_speed_m_s(self) -> float:
        """Speed at t = 0."""
        return self.spec.initial_speed_kmh * KMH

    @property
    def start_station_m(self) -> float:
        """Station of the reference point (CG) at t = 0."""
        return self.spec.start_station_m

    @property
    def event_start_m(self) -> float:
        """Start of the KPI window (CG station)."""
        return self.spec.event_start_m

    @property
    def event_end_m(self) -> float:
        """End of the KPI window (CG station)."""
        return self.spec.event_end_m

    @property
    def driver(self) -> tuple[DriverPhase, ...]:
        """Driver phases."""
        return self.spec.driver


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return shipped_names(SCENARIO_DIR)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name, or a scenario file by path."""
    path = shipped_or_file(name_or_path, SCENARIO_DIR, "scenario")
    src = str(path)
    spec = load_dataclass(ScenarioSpec, read_yaml(path), src)
    return build_scenario(spec, src, base_dir=path.parent)


def build_scenario(spec: ScenarioSpec, source: str = "scenario",
                   base_dir: Path | None = None) -> Scenario:
    """Check cross-field rules and build the road and route of `spec`."""
    if spec.event_end_m <= spec.event_start_m:
        raise ConfigError(source, "event_end_m", "above event_start_m", spec.event_end_m)
    r = spec.route
    if not 0.0 <= spec.start_station_m < r.length_m:
        raise ConfigError(source, "start_station_m", f"within the route [0, {r.length_m}]",
                          spec.start_station_m)
    if spec.road.n_max_cycles_m <= spec.road.n_min_cycles_m:
        raise ConfigError(source, "road.n_max_cycles_m", "above n_min_cycles_m",
                          spec.road.n_max_cycles_m)
    if spec.road.kind == "bump" and 2.0 * spec.road.ramp_m > spec.road.length_m:
        raise ConfigError(source, "road.ramp_m", "at most half of road.length_m",
                          spec.road.ramp_m)
    profile = _road(spec, source, base_dir or Path("."))
    n = math.floor(r.length_m / r.survey_spacing_m + 1e-9) + 1
    stations = np.arange(n) * r.survey_spacing_m
    zl, zr = profile.heights(stations)
    if r.survey_noise_m > 0.0:
        gen = np.random.default_rng(r.survey_seed)
        zl = zl + r.survey_noise_m * gen.standard_normal(n)
        zr = zr + r.survey_noise_m * gen.standard_normal(n)
    route = straight_route(r.length_m, r.survey_spacing_m, r.heading_deg, r.base_lat_deg,
                           r.base_lon_deg, zl, zr, r.origin_east_m, r.origin_north_m)
    if r.kind == "curve":
        east, north = _curve(stations, r)
        route = RouteMap(stations.astype(np.float64), east, north, zl, zr, r.base_lat_deg,
                         r.base_lon_deg)
    return Scenario(spec, profile, route, source)


def _curve(s: np.ndarray, r: RouteSpec) -> tuple[np.ndarray, np.ndarray]:
    """East/north of a straight, an arc and a straight at stations `s` (heading integrated
    exactly: the heading changes linearly with station along the arc)."""
    psi0 = math.radians(r.heading_deg)
    turn = math.radians(r.angle_deg)
    arc = abs(turn) * r.radius_m
    curv = math.copysign(1.0 / r.radius_m, -turn)  # heading is clockwise: left is negative
    s1 = np.clip(s - r.straight_m, 0.0, arc)
    s2 = np.maximum(s - r.straight_m - arc, 0.0)
    sa = np.minimum(s, r.straight_m)
    e = sa * math.sin(psi0)
    n = sa * math.cos(psi0)
    psi = psi0 + curv * s1
    e = e + (np.cos(psi0) - np.cos(psi)) / curv
    n = n + (np.sin(psi) - np.sin(psi0)) / curv
    psi1 = psi0 + curv * arc
    return (r.origin_east_m + e + s2 * math.sin(psi1), r.origin_north_m + n + s2 * math.cos(psi1))


def _road(spec: ScenarioSpec, source: str, base_dir: Path) -> RoadProfile:
    rd, length = spec.road, spec.route.length_m
    if rd.kind == "flat":
        return roads.flat(length, rd.spacing_m)
    if rd.kind == "bump":
        return roads.bump(length, rd.spacing_m, rd.start_m, rd.height_m, rd.length_m,
                          rd.ramp_m, rd.sides, rd.offset_m)
    if rd.kind == "step":
        return roads.step(length, rd.spacing_m, rd.start_m, rd.height_m, rd.sides, rd.offset_m)
    if rd.kind == "iso8608":
        return roads.iso8608(length, rd.spacing_m, rd.iso_class, rd.seed, rd.n_min_cycles_m,
                             rd.n_max_cycles_m, rd.track_m, rd.coherence_decay, rd.waviness,
                             rd.fade_in_m)
    if rd.csv is None:
        raise ConfigError(source, "road.csv", "a CSV path for kind 'csv'")
    csv_path = Path(rd.csv)
    return roads.from_csv(csv_path if csv_path.is_absolute() else base_dir / csv_path,
                          rd.spacing_m)


def with_comfort(scenario: Scenario, enabled: bool) -> Scenario:
    """The same scenario with ComfortEnable forced on or off in every phase."""
    phases = tuple(replace(ph, comfort_enable=enabled) for ph in scenario.spec.driver)
    return replace(scenario, spec=replace(scenario.spec, driver=phases))


@dataclass(frozen=True)
class DriverState:
    """Where the driver is in its phase list."""

    phase: int
    start_s: float
    from_torque: float
    speed_side: float


def driver_start(phases: tuple[DriverPhase, ...], speed_m_s: float) -> DriverState:
    """State at t = 0: the first phase, its torque already reached."""
    return _enter(phases, 0, 0.0, phases[0].torque_nm, speed_m_s)


def _enter(phases: tuple[DriverPhase, ...], i: int, t: float, torque: float,
           speed: float) -> DriverState:
    target = phases[i].until_speed_kmh
    side = 0.0 if target is None else math.copysign(1.0, speed - target * KMH)
    return DriverState(i, t, torque, side)


def driver_step(phases: tuple[DriverPhase, ...], state: DriverState, t: float,
                speed_m_s: float, station_m: float) -> tuple[DriverState, float, bool]:
    """Advance the driver to `t`; returns (state, torque request, ComfortEnable)."""
    torque = _torque(phases[state.phase], state, t)
    if state.phase + 1 < len(phases) and _ended(phases[state.phase], state, t, speed_m_s,
                                                station_m):
        state = _enter(phases, state.phase + 1, t, torque, speed_m_s)
        torque = _torque(phases[state.phase], state, t)
    return state, torque, phases[state.phase].comfort_enable


def _torque(ph: DriverPhase, state: DriverState, t: float) -> float:
    if ph.ramp_s <= 0.0:
        return ph.torque_nm
    frac = min(max((t - state.start_s) / ph.ramp_s, 0.0), 1.0)
    return state.from_torque + (ph.torque_nm - state.from_torque) * frac


def _ended(ph: DriverPhase, state: DriverState, t: float, speed: float,
           station: float) -> bool:
    if ph.until_time_s is not None and t >= ph.until_time_s - 1e-9:
        return True
    if ph.until_station_m is not None and station >= ph.until_station_m:
        return True
    if ph.until_speed_kmh is not None:
        now_side = math.copysign(1.0, speed - ph.until_speed_kmh * KMH)
        return now_side != state.speed_side
    return False
