"""Plant parameters: one YAML file (`sim/plant_default.yaml`) read into frozen dataclasses.

Every number the plant uses lives in the YAML file with its source; this module only
declares the keys, types and ranges (checked by `gateway.common.schema.load_dataclass`) and a few
cross-field checks. Symbols follow Stano et al. 2024, Section 3.2 (eqs 5-27).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from gateway.common.envelope import EnvelopeParams
from gateway.common.schema import ConfigError, load_dataclass, read_yaml, rng, shipped_names

DEFAULT_PARAMS = Path(__file__).with_name("plant_default.yaml")
PRESET_DIR = Path(__file__).with_name("presets")
DEFAULT_PRESET = "quadricycle"
LAYOUTS = ("rear-central", "in-wheel", "4-on-board", "2-on-board")

_POS = rng(1e-9, None)
_NONNEG = rng(0.0, None)


@dataclass(frozen=True)
class MassParams:
    """Masses and inertias (m_tot, m_u,i, I_y of the sprung mass, h_g)."""

    total_kg: float = field(metadata=rng(50.0, 5000.0))
    unsprung_front_kg: float = field(metadata=rng(1.0, 200.0))
    unsprung_rear_kg: float = field(metadata=rng(1.0, 200.0))
    pitch_inertia_kgm2: float = field(metadata=rng(1.0, 10000.0))
    cg_height_m: float = field(metadata=rng(0.05, 2.0))


@dataclass(frozen=True)
class GeometryParams:
    """Wheelbase, CG position (a, b) and tracks."""

    wheelbase_m: float = field(metadata=rng(0.5, 6.0))
    cg_to_front_m: float = field(metadata=rng(0.05, 6.0))
    cg_to_rear_m: float = field(metadata=rng(0.05, 6.0))
    track_front_m: float = field(metadata=rng(0.3, 3.0))
    track_rear_m: float = field(metadata=rng(0.3, 3.0))


@dataclass(frozen=True)
class WheelParams:
    """Rolling radii R_i and spin inertias J_u,y,i of one wheel."""

    radius_front_m: float = field(metadata=rng(0.1, 1.0))
    radius_rear_m: float = field(metadata=rng(0.1, 1.0))
    spin_inertia_front_kgm2: float = field(metadata=rng(0.01, 20.0))
    spin_inertia_rear_kgm2: float = field(metadata=rng(0.01, 20.0))


@dataclass(frozen=True)
class DamperParams:
    """Eq 7: F_c = a1 + b1 atan(c1 v + d1) + b2 atan(c2 v + d2), v = extension rate.

    a1 is not a parameter: it is set so that F_c(0) = 0 (no static damper force).
    """

    b1: float = field(metadata=_NONNEG)
    c1: float = field(metadata=_NONNEG)
    d1: float
    b2: float = field(metadata=_NONNEG)
    c2: float = field(metadata=_NONNEG)
    d2: float


@dataclass(frozen=True)
class AxleSuspensionParams:
    """Vertical spring k_z, damper (eq 7), longitudinal bushing k_x, c_x (eq 13), anti angle."""

    stiffness_n_m: float = field(metadata=rng(100.0, 1e7))
    damper: DamperParams
    bushing_stiffness_n_m: float = field(metadata=rng(100.0, 1e8))
    bushing_damping_ns_m: float = field(metadata=_NONNEG)
    anti_angle_deg: float = field(metadata=rng(-30.0, 30.0))


@dataclass(frozen=True)
class SuspensionParams:
    """Front and rear suspension."""

    front: AxleSuspensionParams
    rear: AxleSuspensionParams


@dataclass(frozen=True)
class TyreParams:
    """Tyre structure (eq 11), simplified Magic Formula with relaxation, contact smoothing."""

    radial_stiffness_front_n_m: float = field(metadata=rng(1e3, 1e7))
    radial_stiffness_rear_n_m: float = field(metadata=rng(1e3, 1e7))
    radial_damping_ns_m: float = field(metadata=_NONNEG)
    tangential_stiffness_n_m: float = field(metadata=_NONNEG)
    tangential_damping_ns_m: float = field(metadata=_NONNEG)
    mf_b: float = field(metadata=_POS)
    mf_c: float = field(metadata=rng(0.1, 3.0))
    mf_d: float = field(metadata=rng(0.05, 3.0))
    mf_e: float = field(metadata=rng(-10.0, 1.0))
    relaxation_length_m: float = field(metadata=rng(0.01, 5.0))
    low_speed_m_s: float = field(metadata=rng(0.01, 10.0))
    contact_smoothing_n: float = field(metadata=rng(0.1, 1000.0))


@dataclass(frozen=True)
class DrivetrainParams:
    """Motor, single reduction, open differential (eqs 23-26), half-shafts (eqs 19-22)."""

    motor_inertia_kgm2: float = field(metadata=rng(1e-4, 10.0))
    gear_ratio: float = field(metadata=rng(1.0, 30.0))
    efficiency: float = field(metadata=rng(0.5, 1.0))
    torque_min_nm: float = field(metadata=rng(-2000.0, 0.0))
    torque_max_nm: float = field(metadata=rng(0.0, 2000.0))
    gear_case_inertia_kgm2: float = field(metadata=_NONNEG)
    side_gear_inertia_kgm2: float = field(metadata=_NONNEG)
    planet_inertia_kgm2: float = field(metadata=_NONNEG)
    planet_ratio: float = field(metadata=_NONNEG)
    halfshaft_inertia_left_kgm2: float = field(metadata=_NONNEG)
    halfshaft_inertia_right_kgm2: float = field(metadata=_NONNEG)
    halfshaft_stiffness_nm_rad: float = field(metadata=rng(10.0, 1e7))
    halfshaft_damping_nms_rad: float = field(metadata=_NONNEG)
    backlash_total_deg: float = field(metadata=rng(0.0, 20.0))
    backlash_shape_per_rad: float = field(metadata=rng(1.0, 1e6))
    # Which plant integrates these parameters: the quadricycle's rear drive with one
    # central motor (sim/vehicle.py, the CAN plant), or one of the paper's 4WD SUV
    # layouts of Table 1 (sim/suv.py, offline studies only; `torque_*_nm`, the gear and
    # the motor inertia are then per motor).
    layout: str = field(default="rear-central", metadata={"choices": LAYOUTS})


@dataclass(frozen=True)
class InverterParams:
    """Torque response: pure delay, then first-order lag (eq 27 with tau_m)."""

    delay_s: float = field(metadata=rng(0.0, 1.0))
    lag_s: float = field(metadata=rng(1e-3, 5.0))
    ready_speed_rad_s: float = field(metadata=_NONNEG)


@dataclass(frozen=True)
class ResistanceParams:
    """Drag (eq 14) and rolling resistance (eq 15), gravity."""

    air_density_kg_m3: float = field(metadata=rng(0.5, 2.0))
    cda_m2: float = field(metadata=rng(0.0, 10.0))
    rolling_f0: float = field(metadata=rng(0.0, 0.1))
    rolling_f2_s2_m2: float = field(metadata=rng(0.0, 1e-3))
    rolling_speed_eps_m_s: float = field(metadata=rng(1e-3, 5.0))
    gravity_m_s2: float = field(metadata=rng(9.7, 9.9))


@dataclass(frozen=True)
class IntegrationParams:
    """Fixed-step RK4: one compiled call per step, `substeps` RK4 steps inside."""

    step_s: float = field(metadata=rng(1e-3, 0.1))
    substeps: int = field(metadata=rng(1, 100))
    compile: bool = True


@dataclass(frozen=True)
class WheelSpeedSensorParams:
    """Toothed-wheel encoders: edges timed by a free-running timer, speed per window."""

    teeth: int = field(metadata=rng(4, 1000))
    timer_resolution_s: float = field(metadata=rng(1e-9, 1e-3))
    edge_jitter_s: float = field(metadata=_NONNEG)
    tooth_pitch_error_rel: float = field(metadata=rng(0.0, 0.1))
    timeout_s: float = field(metadata=rng(0.01, 5.0))


@dataclass(frozen=True)
class SuspensionSensorParams:
    """Wire potentiometers on each corner."""

    noise_mm: float = field(metadata=_NONNEG)


@dataclass(frozen=True)
class ImuParams:
    """Longitudinal/lateral/vertical accelerometer at the CG."""

    noise_m_s2: float = field(metadata=_NONNEG)
    pitch_gravity: bool = True


@dataclass(frozen=True)
class GpsParams:
    """RTK GPS logger (VBOX 3i CAN output)."""

    latency_s: float = field(metadata=rng(0.0, 1.0))
    position_noise_m: float = field(metadata=_NONNEG)
    position_correlation_s: float = field(metadata=rng(1e-3, 1000.0))
    speed_noise_m_s: float = field(metadata=_NONNEG)
    heading_noise_deg: float = field(metadata=_NONNEG)
    satellites: int = field(metadata=rng(0, 64))
    solution_type: int = field(metadata=rng(0, 4))
    position_quality: int = field(metadata=rng(0, 255))
    gps_week: int = field(metadata=rng(0, 65535))
    start_time_of_week_s: float = field(metadata=rng(0.0, 604800.0))
    leap_seconds: float = field(metadata=rng(0.0, 100.0))


@dataclass(frozen=True)
class SensorParams:
    """All plant sensors."""

    wheel_speed: WheelSpeedSensorParams
    suspension: SuspensionSensorParams
    imu: ImuParams
    gps: GpsParams


@dataclass(frozen=True)
class PlantParams:
    """Everything the virtual plant needs."""

    mass: MassParams
    geometry: GeometryParams
    wheels: WheelParams
    suspension: SuspensionParams
    tyre: TyreParams
    drivetrain: DrivetrainParams
    inverter: InverterParams
    resistance: ResistanceParams
    envelope: EnvelopeParams
    integration: IntegrationParams
    sensors: SensorParams

    @property
    def sprung_kg(self) -> float:
        """m_b = m_tot - 2 m_u,F - 2 m_u,R (eq 8)."""
        m = self.mass
        return m.total_kg - 2.0 * (m.unsprung_front_kg + m.unsprung_rear_kg)

    @property
    def backlash_half_rad(self) -> float:
        """alpha, half of the equivalent backlash at the wheel (eq 21)."""
        return math.radians(self.drivetrain.backlash_total_deg) / 2.0


def load_params(path: str | Path | None = None, *, over_default: bool = True) -> PlantParams:
    """Read and validate a plant parameter file (default: the shipped nominal vehicle).

    A file names only the keys it changes: the others keep the shipped nominal vehicle's
    values (as the gateway config does), unless `over_default` is False (a preset, which
    names every key it needs).
    """
    src = str(path or DEFAULT_PARAMS)
    base = None
    if path is not None and over_default and Path(path) != DEFAULT_PARAMS:
        base = load_params(None)
    params = load_dataclass(PlantParams, read_yaml(src), src, base=base)
    _check(params, src)
    return params


def list_presets() -> list[str]:
    """Names of the shipped plant presets (`quadricycle` is sim/plant_default.yaml)."""
    return [DEFAULT_PRESET, *shipped_names(PRESET_DIR)]


def preset_path(name: str) -> Path:
    """The parameter file of a shipped preset; ConfigError for an unknown name."""
    if name == DEFAULT_PRESET:
        return DEFAULT_PARAMS
    path = PRESET_DIR / f"{name}.yaml"
    if not path.exists():
        raise ConfigError("--preset", "", "one of " + ", ".join(list_presets()), name)
    return path


def load_preset(name_or_path: str | Path) -> PlantParams:
    """A shipped preset by name (see `list_presets`) or a parameter file by path."""
    path = Path(name_or_path)
    if path.suffix or path.exists():
        return load_params(path)
    return load_params(preset_path(str(name_or_path)), over_default=False)


def _check(p: PlantParams, src: str) -> None:
    g = p.geometry
    if abs(g.cg_to_front_m + g.cg_to_rear_m - g.wheelbase_m) > 1e-3:
        raise ConfigError(src, "geometry.cg_to_rear_m",
                          f"cg_to_front_m + cg_to_rear_m = wheelbase_m ({g.wheelbase_m})",
                          g.cg_to_rear_m)
    if p.sprung_kg <= 0.0:
        raise ConfigError(src, "mass.total_kg", "more than the four unsprung masses",
                          p.mass.total_kg)
    d = p.drivetrain
    if d.torque_min_nm >= d.torque_max_nm:
        raise ConfigError(src, "drivetrain.torque_max_nm", "above torque_min_nm",
                          d.torque_max_nm)
    i = p.integration
    if i.step_s / i.substeps > 5e-3:
        raise ConfigError(src, "integration.substeps",
                          "RK4 substeps of at most 5 ms (step_s / substeps)", i.substeps)
    if p.envelope.cam_spacing_m >= 2.0 * p.envelope.half_length_m:
        raise ConfigError(src, "envelope.cam_spacing_m", "less than 2 * half_length_m",
                          p.envelope.cam_spacing_m)
