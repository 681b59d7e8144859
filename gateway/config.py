"""The gateway's configuration: one YAML file read once at start-up into frozen dataclasses.

Every key, its type and its range is declared here; `load_config` rejects an unknown key, a
wrong type or an out-of-range value with one `ConfigError` naming the file and the key.
The default file ships with the package (`gateway/default.yaml`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from gateway.common.envelope import EnvelopeParams
from gateway.common.schema import ConfigError, load_dataclass, read_yaml, rng
from gateway.flank import FlankHoldConfig
from gateway.ident import IdentSettings
from gateway.mass import MassSettings
from nmpc.model import ModelParams
from nmpc.ocp import NmpcSettings

DEFAULT_CONFIG = Path(__file__).with_name("default.yaml")


@dataclass(frozen=True)
class BusConfig:
    """The CAN bus: python-can interface and channel."""

    interface: str = field(default="virtual", metadata={"choices": ("virtual", "socketcan")})
    channel: str = "quadgw"
    bitrate: int = field(default=500000, metadata=rng(10000, 1000000))
    rx_buffer_bytes: int = field(default=1048576, metadata=rng(0, 67108864))


@dataclass(frozen=True)
class LoopConfig:
    """The control loop; its period is the DBC cycle time of GW_TorqueCorrection."""

    time_scale: float = field(default=1.0, metadata=rng(0.01, 1000.0))
    max_lag_periods: float = field(default=5.0, metadata=rng(1.0, 1000.0))
    phase_align: bool = True
    phase_margin_ms: float = field(default=0.5, metadata=rng(0.0, 9.0))
    wake_window_ms: float = field(default=2.0, metadata=rng(0.0, 4.0))
    receive: str = field(default="inline", metadata={"choices": ("inline", "thread")})


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the torque correction and the conditions for the active state."""

    corr_max_nm: float = field(default=15.0, metadata=rng(0.0, 30.0))
    rate_up_nm_per_s: float = field(default=1500.0, metadata=rng(0.0, 100000.0))
    rate_down_nm_per_s: float = field(default=3000.0, metadata=rng(0.0, 100000.0))
    window_s: float = field(default=0.25, metadata=rng(0.01, 10.0))
    window_max_delta_nm: float = field(default=25.0, metadata=rng(0.0, 100.0))
    torque_min_nm: float = field(default=-30.0, metadata=rng(-80.0, 0.0))
    torque_max_nm: float = field(default=57.0, metadata=rng(0.0, 80.0))
    speed_min_kmh: float = field(default=5.0, metadata=rng(0.0, 200.0))
    speed_max_kmh: float = field(default=60.0, metadata=rng(0.0, 200.0))
    recovery_s: float = field(default=0.2, metadata=rng(0.0, 60.0))


@dataclass(frozen=True)
class RouteConfig:
    """The surveyed route map used for localisation and preview."""

    map: str | None = None
    max_lateral_m: float = field(default=2.0, metadata=rng(0.0, 100.0))
    max_innovation_m: float = field(default=1.0, metadata=rng(0.0, 100.0))
    min_solution_type: int = field(default=3, metadata=rng(0, 4))
    min_satellites: int = field(default=5, metadata=rng(0, 64))
    gps_latency_s: float = field(default=0.02, metadata=rng(0.0, 1.0))
    gps_gain: float = field(default=0.2, metadata=rng(0.0, 1.0))


@dataclass(frozen=True)
class EstimatorConfig:
    """Speed and acceleration from the front-left (undriven) wheel."""

    accel_cutoff_hz: float = field(default=8.0, metadata=rng(0.1, 50.0))
    process_noise: float = field(default=30.0, metadata=rng(1e-6, 1e6))
    speed_noise: float = field(default=0.02, metadata=rng(1e-6, 10.0))


@dataclass(frozen=True)
class PlausibilityConfig:
    """Physical bounds on the sensor frames without E2E protection (gateway/plausibility.py)."""

    enabled: bool = True
    wheel_accel_max_rad_s2: float = field(default=1000.0, metadata=rng(1.0, 1e5))
    wheel_spread_m_s: float = field(default=1.0, metadata=rng(0.01, 100.0))
    wheel_spread_rel: float = field(default=0.25, metadata=rng(0.0, 10.0))
    motor_speed_tol_rad_s: float = field(default=5.0, metadata=rng(0.01, 1000.0))
    motor_speed_tol_rel: float = field(default=0.1, metadata=rng(0.0, 10.0))
    travel_rate_max_mm_s: float = field(default=4000.0, metadata=rng(1.0, 1e6))
    imu_longitudinal_max_m_s2: float = field(default=15.0, metadata=rng(0.1, 30.0))
    imu_lateral_max_m_s2: float = field(default=15.0, metadata=rng(0.1, 30.0))
    imu_vertical_max_m_s2: float = field(default=20.0, metadata=rng(0.1, 40.0))
    gps_speed_tol_m_s: float = field(default=2.0, metadata=rng(0.01, 100.0))
    gps_position_tol_m: float = field(default=1.0, metadata=rng(0.01, 1000.0))
    gps_time_tol_s: float = field(default=0.5, metadata=rng(0.001, 3600.0))
    speed_max_m_s: float = field(default=40.0, metadata=rng(1.0, 200.0))


@dataclass(frozen=True)
class LoggingConfig:
    """Log level, rate limit of repeated lines, and the optional CAN trace."""

    level: str = field(default="info", metadata={"choices": ("debug", "info", "warning", "error")})
    rate_limit_s: float = field(default=5.0, metadata=rng(0.0, 3600.0))
    trace: str | None = None
    trace_max_bytes: int = field(default=0, metadata=rng(0, 2**40))


@dataclass(frozen=True)
class ControllerConfig:
    """The controller: the NMPC (settings and prediction-model parameters) or passive."""

    kind: str = field(default="nmpc", metadata={"choices": ("nmpc", "passive")})
    speed_ref_tau_s: float = field(default=2.0, metadata=rng(0.01, 1000.0))
    twist_gain_rate: float = field(default=20.0, metadata=rng(0.0, 1e4))
    twist_gain: float = field(default=0.5, metadata=rng(0.0, 0.99))
    flank_hold: FlankHoldConfig = field(default_factory=lambda: FlankHoldConfig(enabled=True))
    nmpc: NmpcSettings = field(default_factory=lambda: NmpcSettings(
        delay_s=0.11, r_du=5e-4, lash_rate_weight=3e-4, prepare_iterations=2))
    model: ModelParams = field(default_factory=lambda: ModelParams(halfshaft_stiffness=3500.0))
    envelope: EnvelopeParams = field(default_factory=lambda: EnvelopeParams(
        half_length_m=0.29, half_height_m=0.14, shape=1.9, cam_spacing_m=0.08, grid_m=0.005))


@dataclass(frozen=True)
class RealtimeConfig:
    """Real-time settings of the loop thread (gateway/realtime.py): scheduling policy and
    priority (the receive thread one priority below), CPU pinning, memory locking."""

    policy: str = field(default="other", metadata={"choices": ("fifo", "rr", "other")})
    priority: int = field(default=40, metadata=rng(2, 99))
    cpus: tuple[int, ...] = field(default=(), metadata=rng(0, 1023, nonempty=False))
    lock_memory: bool = False
    switch_interval_ms: float = field(default=5.0, metadata=rng(0.1, 100.0))


@dataclass(frozen=True)
class GatewayConfig:
    """The whole configuration file."""

    bus: BusConfig = field(default_factory=BusConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    identification: IdentSettings = field(default_factory=lambda: IdentSettings(latency_s=0.01))
    mass_estimation: MassSettings = field(default_factory=lambda: MassSettings(enabled=True))
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)


def load_config(path: str | Path | None = None) -> GatewayConfig:
    """Read and validate a config file (the packaged default when `path` is None)."""
    src = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_yaml(src)
    if data is None:
        raise ConfigError(str(src), "", "a mapping of sections (bus, route, controller, ...); "
                          "the file is empty")
    cfg = load_dataclass(GatewayConfig, data, str(src))
    if cfg.route.map is not None and not Path(cfg.route.map).is_absolute():
        # a relative route map lies beside the config file, wherever it is run from
        cfg = replace(cfg, route=replace(cfg.route, map=str(src.parent / cfg.route.map)))
    if cfg.safety.speed_min_kmh >= cfg.safety.speed_max_kmh:
        raise ConfigError(str(src), "safety.speed_min_kmh",
                          f"a value below safety.speed_max_kmh ({cfg.safety.speed_max_kmh})",
                          cfg.safety.speed_min_kmh)
    _check_identification(cfg, str(src))
    if cfg.mass_estimation.min_kg >= cfg.mass_estimation.max_kg:
        raise ConfigError(str(src), "mass_estimation.min_kg",
                          f"a value below mass_estimation.max_kg ({cfg.mass_estimation.max_kg})",
                          cfg.mass_estimation.min_kg)
    return cfg


def _check_identification(cfg: GatewayConfig, src: str) -> None:
    ident = cfg.identification
    if ident.delay_min_s >= ident.delay_max_s:
        raise ConfigError(src, "identification.delay_min_s",
                          f"a value below identification.delay_max_s ({ident.delay_max_s})",
                          ident.delay_min_s)
    if ident.lag_min_s >= ident.lag_max_s:
        raise ConfigError(src, "identification.lag_min_s",
                          f"a value below identification.lag_max_s ({ident.lag_max_s})",
                          ident.lag_min_s)
