"""Comfort KPIs of the paper (Section 4.3, eqs 45-48) and the one window they are taken on.

Every function works on signals resampled onto a uniform grid (`DT` = 10 ms). The same
definitions serve `quadgw analyze`, the demo, the weight tuning and the tests, so a KPI
printed anywhere in the project means the same number.

- `rms`, `vdv`, `rms_jerk`, `max_abs`: eqs 45, 46, 47, 48 (discretised with the rectangle
  rule on the uniform grid; T2 - T1 = N dt).
- `reference_accel`: eq 37, the acceleration the car would have on a flat road under the
  driver's torque request, for the rear-drive central-motor car (`VehicleConstants`).
- `wheel_accel`: the acceleration from the front-left (undriven) wheel speed, as the paper
  computed it on the experimental car (Section 6.3, Fig. 27).
- `event_from_suspension` and `kpi_window`: where the road event is and the window
  [T1, T2] of the KPIs, in travelled distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

DT = 0.01
"""Sampling period of the common analysis grid [s]."""

DEFAULT_ACCEL_CUTOFF_HZ = 10.0
DEFAULT_WINDOW_BEFORE_M = 1.0
DEFAULT_WINDOW_AFTER_M = 3.0
DEFAULT_EVENT_THRESHOLD_MM = 3.0
DEFAULT_BASELINE_S = 0.05
DEFAULT_MAX_EVENT_M = 1.0

FloatArray = NDArray[np.float64]


class EventNotFoundError(ValueError):
    """No road event could be located in the suspension travels."""


def _arr(x: ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64)


def _nonempty(e: FloatArray, what: str) -> None:
    if e.size == 0:
        raise ValueError(f"{what}: empty signal")


# --- eqs 45-48 ------------------------------------------------------------------------


def rms(e: ArrayLike) -> float:
    """Eq 45: sqrt(1/(T2-T1) * integral of e^2 dt) on a uniform grid, i.e. sqrt(mean(e^2))."""
    a = _arr(e)
    _nonempty(a, "rms")
    return float(np.sqrt(np.mean(a * a)))


def vdv(e: ArrayLike, dt: float = DT) -> float:
    """Eq 46: vibration dose value (integral of e^4 dt)^(1/4) [m s^-1.75 for e in m/s^2]."""
    a = _arr(e)
    _nonempty(a, "vdv")
    if dt <= 0:
        raise ValueError(f"vdv: dt must be positive, got {dt}")
    return float((np.sum(a**4) * dt) ** 0.25)


def jerk(a: ArrayLike, dt: float = DT) -> FloatArray:
    """Time derivative of an acceleration (central differences, one-sided at the ends)."""
    x = _arr(a)
    if x.size < 2:
        raise ValueError("jerk: need at least two samples")
    if dt <= 0:
        raise ValueError(f"jerk: dt must be positive, got {dt}")
    return np.gradient(x, dt)


def rms_jerk(a: ArrayLike, dt: float = DT) -> float:
    """Eq 47: RMS of the longitudinal jerk, the derivative of the acceleration `a`."""
    return rms(jerk(a, dt))


def max_abs(e: ArrayLike) -> float:
    """Eq 48: maximum absolute acceleration error."""
    a = _arr(e)
    _nonempty(a, "max_abs")
    return float(np.max(np.abs(a)))


# --- eq 37 ----------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleConstants:
    """Parameters of eq 37 for the rear-drive L7e quadricycle (central motor, one gear).

    Inertias are per wheel [kg m^2]; `j_motor` is the rotor, reflected through `gear`.
    Rolling resistance f = f0 + f2 v^2 (eq 15), drag 1/2 rho CdA v^2 (eq 14).
    """

    m_tot: float = 554.0
    gear: float = 9.23
    eff: float = 0.95
    r_front: float = 0.27
    r_rear: float = 0.28
    j_wheel_front: float = 0.6
    j_wheel_rear: float = 0.8
    j_motor: float = 0.03
    rho: float = 1.2
    cda: float = 0.90
    f0: float = 0.012
    f2: float = 5e-6
    g: float = 9.81
    wheelbase: float = 1.686

    def __post_init__(self) -> None:
        for name in ("m_tot", "gear", "eff", "r_front", "r_rear", "g", "wheelbase"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleConstants.{name} must be positive, got {value}")
        for name in ("j_wheel_front", "j_wheel_rear", "j_motor", "rho", "cda", "f0", "f2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"VehicleConstants.{name} must be >= 0, got {value}")

    @property
    def m_equiv(self) -> float:
        """Denominator of eq 37: mass plus every rotating inertia reflected to the road [kg]."""
        return (self.m_tot
                + 2 * self.j_wheel_front / self.r_front**2
                + 2 * self.j_wheel_rear / self.r_rear**2
                + self.j_motor * self.gear**2 / self.r_rear**2)


DEFAULT_VEHICLE = VehicleConstants()
"""The nominal car (defaults of `VehicleConstants`)."""


def resistance_force(speed_mps: ArrayLike, vp: VehicleConstants = DEFAULT_VEHICLE) -> FloatArray:
    """F_roll + F_drag (eqs 14-15), opposing the motion (zero at standstill) [N]."""
    v = _arr(speed_mps)
    f_roll = (vp.f0 + vp.f2 * v * v) * vp.m_tot * vp.g * np.sign(v)
    f_drag = 0.5 * vp.rho * vp.cda * v * np.abs(v)
    return np.asarray(f_roll + f_drag, dtype=np.float64)


def reference_accel(torque_request_nm: ArrayLike, speed_mps: ArrayLike,
                    vp: VehicleConstants = DEFAULT_VEHICLE) -> FloatArray:
    """Eq 37: (T_req gear eff / R_rear - F_roll - F_drag) / m_equiv [m/s^2].

    `torque_request_nm` is the driver's request at the motor (VCU_TorqueRequest, without the
    gateway correction): the road irregularities are deliberately left out of the reference.
    """
    t = _arr(torque_request_nm)
    traction = t * vp.gear * vp.eff / vp.r_rear
    return np.asarray((traction - resistance_force(speed_mps, vp)) / vp.m_equiv,
                      dtype=np.float64)


def reference_speed(torque_request_nm: ArrayLike, v0: float, dt: float = DT,
                    vp: VehicleConstants = DEFAULT_VEHICLE) -> FloatArray:
    """Speed of the eq-37 reference vehicle from `v0` (Heun steps of dv/dt = a_ref(T, v))."""
    t = _arr(torque_request_nm)
    _nonempty(t, "reference_speed")
    k_t = vp.gear * vp.eff / vp.r_rear
    k_roll, k_drag, m_eq = vp.m_tot * vp.g, 0.5 * vp.rho * vp.cda, vp.m_equiv

    def accel(torque: float, v: float) -> float:  # eq 37 on floats (this loop is hot)
        sign = (v > 0) - (v < 0)
        resist = (vp.f0 + vp.f2 * v * v) * k_roll * sign + k_drag * v * abs(v)
        return (torque * k_t - resist) / m_eq

    out = np.empty_like(t)
    v = out[0] = float(v0)
    tq = t.tolist()
    for k in range(t.size - 1):
        a0 = accel(tq[k], v)
        v = v + 0.5 * dt * (a0 + accel(tq[k + 1], v + dt * a0))
        out[k + 1] = v
    return out


# --- acceleration from the undriven wheel ----------------------------------------------


def lowpass(x: ArrayLike, dt: float = DT, cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ) -> FloatArray:
    """Zero-phase 2nd-order Butterworth low-pass (scipy `filtfilt`, forward and backward).

    Running the filter both ways cancels its phase lag (the KPIs compare the signal with
    the reference sample by sample) and squares its magnitude: -6 dB at `cutoff_hz`,
    -80 dB/decade above it. Edges are padded by odd reflection over five cutoff periods
    (longer than filtfilt's default), so a ramp passes unchanged up to the ends.
    """
    from scipy.signal import butter, filtfilt

    y = _arr(x)
    nyquist = 0.5 / dt
    if not 0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie in (0, {nyquist:g}) Hz")
    b, a = butter(2, cutoff_hz, btype="low", fs=1.0 / dt)
    if y.size <= 3 * max(len(a), len(b)):
        raise ValueError(f"signal too short to filter ({y.size} samples)")
    padlen = min(y.size - 1, max(3 * max(len(a), len(b)), round(5.0 / (cutoff_hz * dt))))
    return np.asarray(filtfilt(b, a, y, padlen=padlen), dtype=np.float64)


def wheel_speed(omega_fl: ArrayLike, dt: float = DT, cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ,
                r_front: float = VehicleConstants.r_front) -> FloatArray:
    """Vehicle speed from the front-left wheel: omega R_front, low-passed (`lowpass`) [m/s]."""
    return lowpass(_arr(omega_fl) * r_front, dt, cutoff_hz)


def wheel_accel(omega_fl: ArrayLike, dt: float = DT, cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ,
                r_front: float = VehicleConstants.r_front) -> FloatArray:
    """Acceleration from the front-left undriven wheel speed, as on the real car (Sec. 6.3).

    speed = omega R_front; zero-phase 2nd-order Butterworth low-pass at `cutoff_hz`
    (`lowpass`); central difference. The default 10 Hz keeps the body and speed
    oscillations the controller acts on (below about 5 Hz) and most of the hub fore-aft
    mode, while the differentiated wheel-speed quantisation (0.005 rad/s per bit, about
    0.13 m/s^2 per bit at 100 Hz) is cut by 20 dB or more above about 30 Hz.
    """
    return jerk(wheel_speed(omega_fl, dt, cutoff_hz, r_front), dt)


def travelled_distance(omega_fl: ArrayLike, dt: float = DT,
                       r_front: float = VehicleConstants.r_front) -> FloatArray:
    """Distance from the first sample: trapezoid integral of omega_FL R_front [m]."""
    v = _arr(omega_fl) * r_front
    _nonempty(v, "travelled_distance")
    d = np.zeros_like(v)
    d[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)
    return d


# --- the road event and the KPI window ---------------------------------------------------


@dataclass(frozen=True)
class RoadEvent:
    """Where the front axle meets (`start_m`) and leaves (`end_m`) the road event [m]."""

    start_m: float
    end_m: float
    detected: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_m) and math.isfinite(self.end_m)):
            raise ValueError(f"event bounds must be finite, got {self.start_m}, {self.end_m}")
        if self.end_m < self.start_m:
            raise ValueError(f"event ends ({self.end_m} m) before it starts ({self.start_m} m)")

    @classmethod
    def parse(cls, text: str) -> RoadEvent:
        """`START:END` in metres of travelled distance (the `--event-m` option)."""
        try:
            start, end = (float(p) for p in text.split(":"))
        except ValueError:
            raise ValueError(f"expected START:END in metres, got {text!r}") from None
        return cls(start, end)


def event_from_suspension(distance: ArrayLike, travel_fl: ArrayLike, travel_fr: ArrayLike,
                          dt: float = DT, threshold_mm: float = DEFAULT_EVENT_THRESHOLD_MM,
                          baseline_s: float = DEFAULT_BASELINE_S,
                          max_event_m: float = DEFAULT_MAX_EVENT_M,
                          min_speed_mps: float = 1.0) -> RoadEvent:
    """Locate the road event from the front suspension travels (deterministic rule).

    Start: the first sample, while the car moves faster than `min_speed_mps`, at which FL
    or FR deviates by more than `threshold_mm` from its median over the preceding
    `baseline_s`, for two samples in a row (a single-sample glitch is not an event). The
    short causal median separates by rate: the pitch of a full torque release through the
    160 ms motor lag (about 12 mm, 55 mm/s at most) stays within 2 mm of a 50 ms median,
    a bump compresses the suspension by several mm within that time at any speed above
    about 2 m/s. End: the first later sample at which both front travels are back within
    the threshold of the medians before the start, capped at `max_event_m` after the
    start. Raises `EventNotFoundError` if no sample qualifies.
    """
    d = _arr(distance)
    x = np.vstack([_arr(travel_fl), _arr(travel_fr)])
    if x.shape[1] != d.size:
        raise ValueError("distance and suspension travels differ in length")
    n_base = max(1, round(baseline_s / dt))
    if d.size <= n_base + 1:
        raise EventNotFoundError(f"trace too short ({d.size} samples) to find a road event")
    windows = np.lib.stride_tricks.sliding_window_view(x, n_base, axis=1)[:, :-1]
    base = np.median(windows, axis=2)  # base[:, j] is the median of x[:, j : j + n_base]
    dev = np.max(np.abs(x[:, n_base:] - base), axis=0)
    speed = np.gradient(d, dt)[n_base:]
    above = (dev > threshold_mm) & (speed > min_speed_mps)
    hits = np.flatnonzero(above[:-1] & above[1:])
    if hits.size == 0:
        raise EventNotFoundError(
            f"no front suspension travel left its {baseline_s:g} s median by more than "
            f"{threshold_mm:g} mm while moving; give the event with --event-m START:END")
    k0 = int(hits[0]) + n_base
    b0 = base[:, k0 - n_base]
    back = np.flatnonzero(np.max(np.abs(x[:, k0:] - b0[:, None]), axis=0) <= threshold_mm)
    k1 = k0 + int(back[0]) if back.size else d.size - 1
    start = float(d[k0])
    return RoadEvent(start, min(float(d[k1]), start + max_event_m), detected=True)


def kpi_window(event: RoadEvent, wheelbase: float = VehicleConstants.wheelbase,
               before_m: float = DEFAULT_WINDOW_BEFORE_M,
               after_m: float = DEFAULT_WINDOW_AFTER_M) -> tuple[float, float]:
    """[T1, T2] in distance: `before_m` ahead of the front axle reaching the event to
    `after_m` past the rear axle leaving it (front end + wheelbase)."""
    if before_m < 0 or after_m < 0:
        raise ValueError("window margins must be >= 0")
    return event.start_m - before_m, event.end_m + wheelbase + after_m


# --- the KPI set -------------------------------------------------------------------------

KPI_KEYS = ("rms_acc_error", "vdv", "rms_jerk", "max_acc_error", "rms_wheel_acc_error",
            "rms_speed_osc", "p2p_speed_osc")
KPI_UNITS = {"rms_acc_error": "m/s^2", "vdv": "m/s^1.75", "rms_jerk": "m/s^3",
             "max_acc_error": "m/s^2", "rms_wheel_acc_error": "m/s^2", "rms_speed_osc": "m/s",
             "p2p_speed_osc": "m/s"}


@dataclass(frozen=True)
class KpiSignals:
    """The inputs of the KPIs on the uniform grid, and what is derived from them.

    accel_body: IMU_Accel.AccelLongitudinal [m/s^2]; omega_fl: WheelSpeeds.WheelSpeedFL
    [rad/s]; torque_request: VCU_TorqueRequest.TorqueRequest [N m at the motor].
    """

    accel_body: FloatArray
    omega_fl: FloatArray
    torque_request: FloatArray
    dt: float = DT
    cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ
    vp: VehicleConstants = DEFAULT_VEHICLE

    def __post_init__(self) -> None:
        n = {len(self.accel_body), len(self.omega_fl), len(self.torque_request)}
        if len(n) != 1:
            raise ValueError(f"KPI signals differ in length: {sorted(n)}")
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, got {self.dt}")

    @property
    def speed(self) -> FloatArray:
        """Vehicle speed from the FL wheel (`wheel_speed`) [m/s]."""
        return wheel_speed(self.omega_fl, self.dt, self.cutoff_hz, self.vp.r_front)

    @property
    def accel_wheel(self) -> FloatArray:
        """Acceleration from the FL wheel (`wheel_accel`) [m/s^2]."""
        return wheel_accel(self.omega_fl, self.dt, self.cutoff_hz, self.vp.r_front)

    @property
    def accel_ref(self) -> FloatArray:
        """Eq 37 reference at the measured speed [m/s^2]."""
        return reference_accel(self.torque_request, self.speed, self.vp)

    @property
    def distance(self) -> FloatArray:
        """Travelled distance of the front axle from the first sample [m]."""
        return travelled_distance(self.omega_fl, self.dt, self.vp.r_front)


@dataclass(frozen=True)
class KpiSet:
    """Eqs 45-48 on the body acceleration, plus the wheel-acceleration and speed measures."""

    rms_acc_error: float
    vdv: float
    rms_jerk: float
    max_acc_error: float
    rms_wheel_acc_error: float
    rms_speed_osc: float
    p2p_speed_osc: float

    def as_dict(self) -> dict[str, float]:
        """The KPIs by name, in `KPI_KEYS` order."""
        return asdict(self)


def window_slice(distance: ArrayLike, window: tuple[float, float]) -> slice:
    """Samples from the first at or past window[0] up to the last not past window[1]."""
    d = _arr(distance)
    lo, hi = window
    if hi <= lo:
        raise ValueError(f"empty KPI window {window}")
    inside = np.flatnonzero(d >= lo)
    if inside.size == 0:
        raise ValueError(f"KPI window {window} starts after the trace ends ({d[-1]:.2f} m)")
    i0 = int(inside[0])
    past = np.flatnonzero(d[i0:] > hi)
    i1 = i0 + int(past[0]) if past.size else d.size
    if i1 - i0 < 3:
        raise ValueError(f"KPI window {window} holds fewer than 3 samples")
    return slice(i0, i1)


def compute_kpi_set(signals: KpiSignals, window: tuple[float, float]) -> KpiSet:
    """The KPIs of `signals` in `window` (metres of travelled distance, see `kpi_window`).

    Errors are taken against the eq-37 reference; the reference speed is integrated from
    the measured speed at the window start. Derivatives and filters run on the whole
    trace before windowing, so the window edges carry no end effects.
    """
    s = window_slice(signals.distance, window)
    speed = signals.speed
    a_ref = reference_accel(signals.torque_request, speed, signals.vp)
    err = (signals.accel_body - a_ref)[s]
    wheel_err = (signals.accel_wheel - a_ref)[s]
    v_ref = reference_speed(signals.torque_request[s], float(speed[s.start]), signals.dt,
                            signals.vp)
    dv = speed[s] - v_ref
    return KpiSet(
        rms_acc_error=rms(err), vdv=vdv(err, signals.dt),
        rms_jerk=rms(jerk(signals.accel_body, signals.dt)[s]), max_acc_error=max_abs(err),
        rms_wheel_acc_error=rms(wheel_err), rms_speed_osc=rms(dv),
        p2p_speed_osc=float(np.ptp(dv)))


def compute_kpis(signals: KpiSignals, window: tuple[float, float]) -> dict[str, float]:
    """`compute_kpi_set` as a dict with exactly the `KPI_KEYS`."""
    return compute_kpi_set(signals, window).as_dict()


def reduction_pct(passive: Mapping[str, float], other: Mapping[str, float]) -> dict[str, float]:
    """100 (passive - other) / passive per KPI key of both; NaN where passive is 0 or NaN."""
    out: dict[str, float] = {}
    for key, p in passive.items():
        if key not in other:
            continue
        o = other[key]
        ok = math.isfinite(p) and math.isfinite(o) and p != 0
        out[key] = 100.0 * (p - o) / p if ok else math.nan
    return out
