"""Prediction model: the rigid direct-drive rear-drive quadricycle (Stano et al. 2024, §6.2).

A full-car-in-pitch model built from the '2 on-board' equations of §3.2 with the §6.2
simplifications (no differential internals, no half-shaft torsion) and both axles, so
that front-wheel bump hits are predicted as well as rear ones:

* sprung mass: longitudinal speed (eq 12 written for the whole body), heave (eq 5) and
  pitch (ISO sign: positive nose down);
* each corner FL, FR, RL, RR: hub longitudinal displacement relative to the body centre
  of mass, whose bushing deflection ``dx + pitch*(h_s - R)`` loads the linear bushing of
  eq 13 (hub balance eq 17); hub vertical displacement (eq 10) on a linear suspension
  (eq 6, with the damper of eq 7 linearised);
* tyre: radial and tangential spring-dampers on the effective road height ``w`` and slope
  ``tan(beta)`` (eq 11; ``w_dot = v*tan(beta)``). Eq 11 gives the vertical force; its
  elements reach the road through a frictionless roller (§3.2), so the resultant is
  normal to the effective surface and the longitudinal force is ``-F_z*tan(beta)``. The
  tyre never lifts off (linear);
* rear wheels roll without slip; wheel spin inertia plus the motor rotor reflected
  through the gear (``J_m*i^2``, split evenly, exact for the common mode) are lumped into
  the rear hubs' longitudinal inertia; the drive force at each rear hub is
  ``T_m*i*eta/(2*R_r)`` (open differential) and the body carries the reaction torque
  ``-T_m*i*eta``; front wheels are undriven, their spin inertia an apparent mass (eq 16);
* aerodynamic drag on the body (eq 14) and rolling resistance at each hub from its static
  load (eq 15); forward travel is assumed;
* motor torque: first-order lag on the total command, request plus correction (eq 27);
* drivetrain: the motor rotor and gear (``J_m*i^2`` at the wheel side) drive the rear
  wheels through the half-shafts' common-mode twist, a stiffness and damping with the
  backlash dead band of eqs 19-22 (smooth, eq 22 in tanh form; open differential, equal
  sides, so eqs 23-26 reduce to the case). A correction that takes the drivetrain from
  the coast flank to the drive flank (or back) crosses the lash first, then engages with
  a jolt: the rigid §6.2 model cannot predict either. ``halfshaft_stiffness`` 0 restores
  the rigid drivetrain (rotor lumped into the rear hubs, the twist states idle).

Output: the sprung-mass longitudinal acceleration (eq 35). Vertical states are measured
from the static equilibrium at rest on a flat road; gravity and the static preloads are
written out, so that the tyre load in ``-F_z*tan(beta)`` is the total one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.common.schema import rng

FloatArray = NDArray[np.float64]

CORNERS: tuple[str, ...] = ("FL", "FR", "RL", "RR")

STATE_NAMES: tuple[str, ...] = (
    "v",  # sprung-mass longitudinal speed [m/s]
    "z_b",  # heave of the sprung-mass centre of mass, up positive [m]
    "pitch",  # pitch angle, nose down positive [rad]
    "z_b_dot",
    "pitch_dot",
    *(f"dx_{c}" for c in CORNERS),  # hub longitudinal position minus body's [m]
    *(f"dx_dot_{c}" for c in CORNERS),
    *(f"z_u_{c}" for c in CORNERS),  # hub vertical displacement, up positive [m]
    *(f"z_u_dot_{c}" for c in CORNERS),
    "T_m",  # applied motor torque [N m]
    "twist",  # half-shaft twist per side at the wheel, lash included [rad]
    "twist_rate",  # differential case speed minus rear wheel speed [rad/s]
)
N_STATES = len(STATE_NAMES)

IX_V = 0
IX_ZB = 1
IX_PITCH = 2
IX_ZB_DOT = 3
IX_PITCH_DOT = 4
IX_DX = slice(5, 9)
IX_DX_DOT = slice(9, 13)
IX_ZU = slice(13, 17)
IX_ZU_DOT = slice(17, 21)
IX_TM = 21
IX_TW = 22
IX_TW_DOT = 23


def _pos(default: float) -> Any:
    return field(default=default, metadata=rng(0.0, None, positive=True))


@dataclass(frozen=True)
class ModelParams:
    """Nominal vehicle (one occupant); SI units, motor torques at the motor shaft."""

    mass_total: float = _pos(554.0)
    mass_unsprung_front: float = _pos(18.0)  # per corner
    mass_unsprung_rear: float = _pos(24.0)
    wheelbase: float = _pos(1.686)
    cg_to_front: float = _pos(0.96)  # a; b = wheelbase - a
    cg_height: float = _pos(0.45)
    pitch_inertia: float = _pos(300.0)  # sprung mass
    radius_front: float = _pos(0.27)
    radius_rear: float = _pos(0.28)
    wheel_inertia_front: float = _pos(0.6)
    wheel_inertia_rear: float = _pos(0.8)
    motor_inertia: float = field(default=0.03, metadata=rng(0.0, None))
    gear_ratio: float = _pos(9.23)
    efficiency: float = field(default=0.95, metadata=rng(0.01, 1.0))
    torque_min: float = field(default=-30.0, metadata=rng(None, 0.0))
    torque_max: float = _pos(57.0)
    pure_delay: float = field(default=0.100, metadata=rng(0.0, 1.0))
    motor_lag: float = _pos(0.160)
    air_density: float = _pos(1.2)
    cda: float = field(default=0.90, metadata=rng(0.0, None))
    roll_f0: float = field(default=0.012, metadata=rng(0.0, 0.5))
    roll_f2: float = field(default=5e-6, metadata=rng(0.0, 0.01))
    susp_stiffness_front: float = _pos(15e3)
    susp_stiffness_rear: float = _pos(20e3)
    susp_damping_front: float = field(default=1000.0, metadata=rng(0.0, None))
    susp_damping_rear: float = field(default=1200.0, metadata=rng(0.0, None))
    bush_stiffness_front: float = _pos(1.2e5)
    bush_stiffness_rear: float = _pos(1.8e5)
    bush_damping_front: float = field(default=600.0, metadata=rng(0.0, None))
    bush_damping_rear: float = field(default=800.0, metadata=rng(0.0, None))
    tyre_radial_stiffness_front: float = _pos(130e3)
    tyre_radial_stiffness_rear: float = _pos(150e3)
    tyre_radial_damping: float = field(default=150.0, metadata=rng(0.0, None))
    tyre_tangential_stiffness: float = field(default=30e3, metadata=rng(0.0, None))
    tyre_tangential_damping: float = field(default=50.0, metadata=rng(0.0, None))
    gravity: float = _pos(9.81)
    # per side, effective: the half-shaft in series with the tyre's slip (3500 fits the
    # car's 6.7 Hz shuffle after a lash crossing); 0: the rigid drivetrain of §6.2
    halfshaft_stiffness: float = field(default=0.0, metadata=rng(0.0, None))
    halfshaft_damping: float = field(default=20.0, metadata=rng(0.0, None))  # per side
    backlash_half: float = field(default=0.01745, metadata=rng(0.0, 1.0))  # alpha [rad]
    lash_shape: float = _pos(300.0)  # eq 22 a_d [1/rad], softer than the car's

    @property
    def compliant(self) -> bool:
        """Whether the drivetrain twists (eqs 19-22) or is rigid (§6.2)."""
        return self.halfshaft_stiffness > 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = f.metadata.get("min"), f.metadata.get("max")
            bad = not math.isfinite(value) or (lo is not None and value < lo)
            bad = bad or (hi is not None and value > hi)
            if bad or (f.metadata.get("positive") and value <= 0.0):
                raise ValueError(f"ModelParams.{f.name}: invalid value {value!r}")
        if not 0.0 < self.cg_to_front < self.wheelbase:
            raise ValueError("ModelParams.cg_to_front must lie inside the wheelbase")
        if self.mass_sprung <= 0.0:
            raise ValueError("ModelParams: unsprung masses exceed the total mass")
        if self.sprung_cg_height <= 0.0 or not 0.0 < self.sprung_cg_to_front < self.wheelbase:
            raise ValueError("ModelParams: the sprung centre of mass falls outside the body")

    # Derived quantities -------------------------------------------------------------
    @property
    def cg_to_rear(self) -> float:
        """b, the distance from the centre of mass to the rear axle."""
        return self.wheelbase - self.cg_to_front

    @property
    def mass_sprung(self) -> float:
        return self.mass_total - 2.0 * (self.mass_unsprung_front + self.mass_unsprung_rear)

    @property
    def sprung_cg_to_front(self) -> float:
        """a_s: the sprung mass alone (front hubs on the front axle, rear hubs on the rear)."""
        moment = self.mass_total * self.cg_to_front - 2.0 * self.mass_unsprung_rear * self.wheelbase
        return moment / self.mass_sprung

    @property
    def sprung_cg_height(self) -> float:
        hubs = 2.0 * (self.mass_unsprung_front * self.radius_front
                      + self.mass_unsprung_rear * self.radius_rear)
        return (self.mass_total * self.cg_height - hubs) / self.mass_sprung

    @property
    def mass_equivalent(self) -> float:
        """Translating mass plus rotating inertias reflected to the road (eq 37 denominator)."""
        return (self.mass_total + 2.0 * self.wheel_inertia_front / self.radius_front**2
                + (2.0 * self.wheel_inertia_rear + self.motor_inertia * self.gear_ratio**2)
                / self.radius_rear**2)

    def drive_force(self, torque: Any) -> Any:
        """Total tractive force of a motor torque (both rear wheels)."""
        return torque * self.gear_ratio * self.efficiency / self.radius_rear


@functools.lru_cache(maxsize=16)
def _corner_table(p: ModelParams) -> dict[str, FloatArray]:
    """Per-corner constants in CORNERS order (cached: do not modify)."""
    front, rear = (0, 1), (2, 3)

    def per(fv: float, rv: float) -> FloatArray:
        out = np.empty(4)
        out[list(front)] = fv
        out[list(rear)] = rv
        return out

    m_u = per(p.mass_unsprung_front, p.mass_unsprung_rear)
    radius = per(p.radius_front, p.radius_rear)
    motor = 0.0 if p.compliant else 0.5 * p.motor_inertia * p.gear_ratio**2  # rigid: lumped
    spin = per(p.wheel_inertia_front, p.wheel_inertia_rear + motor)
    k_r = per(p.tyre_radial_stiffness_front, p.tyre_radial_stiffness_rear)
    by_mass = _mass_entries(p, p.mass_total)
    return {
        # corner position ahead of the sprung centre of mass, bushing height below it,
        # static tyre load, static suspension force, static tyre deflection
        **{k: np.array(by_mass[k], dtype=np.float64)
           for k in ("x", "lever", "fz0", "fs0", "delta0")},
        "m_u": m_u,
        "m_hub": m_u + spin / radius**2,  # apparent longitudinal mass of the hub
        "radius": radius,
        "k_s": per(p.susp_stiffness_front, p.susp_stiffness_rear),
        "c_s": per(p.susp_damping_front, p.susp_damping_rear),
        "k_x": per(p.bush_stiffness_front, p.bush_stiffness_rear),
        "c_x": per(p.bush_damping_front, p.bush_damping_rear),
        "k_r": k_r,
        "drive": per(0.0, 0.5 * p.gear_ratio * p.efficiency / p.radius_rear),
        "shaft": per(0.0, 0.5 / p.radius_rear),  # hub force per N m of half-shaft torque
    }


def _mass_entries(p: ModelParams, mass: Any) -> dict[str, Any]:
    """The entries of `_corner_table` that depend on the total mass, in CORNERS order, for
    a total mass `mass` that may be symbolic (a run-time parameter of the NMPC): the sprung
    centre of mass moves with it (the `ModelParams` properties of the same names, the same
    arithmetic), and the static loads scale with it."""
    m_s = mass - 2.0 * (p.mass_unsprung_front + p.mass_unsprung_rear)
    a_s = (mass * p.cg_to_front - 2.0 * p.mass_unsprung_rear * p.wheelbase) / m_s
    hubs = 2.0 * (p.mass_unsprung_front * p.radius_front + p.mass_unsprung_rear * p.radius_rear)
    h_s = (mass * p.cg_height - hubs) / m_s
    b_s = p.wheelbase - a_s
    f_front = mass * p.gravity * p.cg_to_rear / (2.0 * p.wheelbase)
    f_rear = mass * p.gravity * p.cg_to_front / (2.0 * p.wheelbase)
    fz0 = [f_front, f_front, f_rear, f_rear]
    m_u = [p.mass_unsprung_front] * 2 + [p.mass_unsprung_rear] * 2
    k_r = [p.tyre_radial_stiffness_front] * 2 + [p.tyre_radial_stiffness_rear] * 2
    return {"x": [a_s, a_s, -b_s, -b_s],
            "lever": [h_s - p.radius_front] * 2 + [h_s - p.radius_rear] * 2,
            "fz0": fz0, "fs0": [f - m * p.gravity for f, m in zip(fz0, m_u, strict=True)],
            "delta0": [f / k for f, k in zip(fz0, k_r, strict=True)], "mass_sprung": m_s}


def _table(p: ModelParams, mass: Any) -> tuple[dict[str, Any], Any]:
    """Corner constants and the sprung mass: the cached ones, or at total mass `mass`."""
    if mass is None:
        return _corner_table(p), p.mass_sprung
    entries = _mass_entries(p, mass)
    return {**_corner_table(p), **entries}, entries["mass_sprung"]


def halfshaft_torque(twist: Any, rate: Any, p: ModelParams) -> Any:
    """Torque of both half-shafts (eqs 19-22, dead band smoothed as eq 22 in tanh form)."""
    alpha, a_d = p.backlash_half, p.lash_shape
    f1 = 0.5 * (1.0 + ca.tanh(a_d * (twist - alpha)))  # drive flank
    f2 = 0.5 * (1.0 + ca.tanh(-a_d * (twist + alpha)))  # coast flank
    k, c = p.halfshaft_stiffness, p.halfshaft_damping
    return 2.0 * (k * (twist - alpha) * f1 + k * (twist + alpha) * f2 + c * rate * (f1 + f2))


def case_inertia(p: ModelParams) -> float:
    """Rotor and gear reflected to the wheel side, ``J_m*i^2`` (eq 26's J_eq1, no gears)."""
    return p.motor_inertia * p.gear_ratio**2


def rolling_resistance(v: Any, p: ModelParams, mass: Any = None) -> Any:
    """Total rolling resistance force, eq 15 applied to the whole vehicle (of total mass
    `mass`, symbolic or not; None: the parameters' own)."""
    m = p.mass_total if mass is None else mass
    return (p.roll_f0 + p.roll_f2 * v**2) * m * p.gravity


def drag(v: Any, p: ModelParams) -> Any:
    """Aerodynamic drag, eq 14."""
    return 0.5 * p.air_density * p.cda * v**2


def reference_accel(torque_request: float, v: float, params: ModelParams) -> float:
    """Flat-road acceleration from the driver's motor torque request (eq 37)."""
    force = params.drive_force(torque_request) - rolling_resistance(v, params) - drag(v, params)
    return float(force / params.mass_equivalent)


def dynamics(x: Any, torque_cmd: Any, w: Any, tan_beta: Any, p: ModelParams,
             mass: Any = None) -> Any:
    """State derivative (CasADi SX/MX): x (24), motor command, road w (4), tan(beta) (4).

    Body: eq 12 (longitudinal, all four bushings and drag eq 14), eq 5 (heave), pitch
    moment of the suspension and bushing forces and the drive reaction. Hubs: eq 17
    (longitudinal, bushing eq 13, tyre eq 11 resolved normal to the road, rolling
    resistance eq 15, rear drive force; apparent mass eq 16) and eq 10 (vertical,
    suspension eq 6-7 linear, tyre eq 11). Motor: eq 27. Drivetrain: half-shaft torque
    eqs 19-22 between the case (eqs 24-26, equal sides) and the rear wheels. `mass`: the
    total mass, when it is a run-time parameter (None: `p.mass_total`).
    """
    if not p.compliant:
        return _dynamics(x, torque_cmd, w, tan_beta, p, None, mass)
    return _dynamics(x, torque_cmd, w, tan_beta, p,
                     halfshaft_torque(x[IX_TW], x[IX_TW_DOT], p), mass)


def _dynamics(x: Any, torque_cmd: Any, w: Any, tan_beta: Any, p: ModelParams,
              t_shaft: Any, mass: Any = None) -> Any:
    """`dynamics` with the half-shaft torque `t_shaft` given (None: rigid drivetrain)."""
    c, m_s = _table(p, mass)
    v, z_b, pitch, z_b_dot, pitch_dot = x[0], x[1], x[2], x[3], x[4]
    t_m = x[IX_TM]
    bush_body = []
    susp = []
    tyre_z = []
    for i in range(4):
        dx, dx_dot = x[IX_DX.start + i], x[IX_DX_DOT.start + i]
        z_u, z_u_dot = x[IX_ZU.start + i], x[IX_ZU_DOT.start + i]
        # eq 13: bushing force on the body (forward positive), deflection at hub height
        defl = dx + pitch * c["lever"][i]
        defl_dot = dx_dot + pitch_dot * c["lever"][i]
        bush_body.append(c["k_x"][i] * defl + c["c_x"][i] * defl_dot)
        # eq 6-7 (linear): suspension force, up on the body, down on the hub
        travel = z_u - (z_b - c["x"][i] * pitch)
        travel_dot = z_u_dot - (z_b_dot - c["x"][i] * pitch_dot)
        susp.append(c["fs0"][i] + c["k_s"][i] * travel + c["c_s"][i] * travel_dot)
        # eq 11: vertical tyre force from the radial and tangential elements
        tb = tan_beta[i]
        cos_b = 1.0 / ca.sqrt(1.0 + tb**2)
        sin_b = tb * cos_b
        k_t, c_t = p.tyre_tangential_stiffness, p.tyre_tangential_damping
        delta = c["delta0"][i] + w[i] - z_u
        delta_dot = v * tb - z_u_dot
        tyre_z.append((c["k_r"][i] * cos_b - k_t * sin_b) * delta
                      + (p.tyre_radial_damping * cos_b - c_t * sin_b) * delta_dot)
    # eq 12 for the whole sprung mass
    accel = (sum(bush_body) - drag(v, p)) / m_s
    roll_coef = p.roll_f0 + p.roll_f2 * v**2
    dx_ddot = []
    z_u_ddot = []
    drive = c["drive"] * t_m if t_shaft is None else c["shaft"] * t_shaft
    for i in range(4):
        f_hub = (-bush_body[i] - tyre_z[i] * tan_beta[i] - roll_coef * c["fz0"][i]
                 + drive[i])
        dx_ddot.append(f_hub / c["m_hub"][i] - accel)  # eq 17, relative to the body
        z_u_ddot.append((tyre_z[i] - susp[i]) / c["m_u"][i] - p.gravity)  # eq 10
    z_b_ddot = sum(susp) / m_s - p.gravity  # eq 5
    pitch_moment = (-sum(c["x"][i] * susp[i] for i in range(4))
                    - sum(bush_body[i] * c["lever"][i] for i in range(4))
                    - (p.gear_ratio * p.efficiency * t_m if t_shaft is None else t_shaft))
    t_m_dot = (torque_cmd - t_m) / p.motor_lag  # eq 27
    rates = [x[IX_DX_DOT.start + i] for i in range(4)]
    vrates = [x[IX_ZU_DOT.start + i] for i in range(4)]
    if t_shaft is None:
        tw_ddot: Any = 0.0
    else:  # eqs 24-26: the case against the mean rear wheel (rolling without slip)
        case = (p.gear_ratio * p.efficiency * t_m - t_shaft) / case_inertia(p)
        wheel = 0.5 * (dx_ddot[2] + dx_ddot[3]) / p.radius_rear + accel / p.radius_rear
        tw_ddot = case - wheel
    return ca.vertcat(accel, z_b_dot, pitch_dot, z_b_ddot, pitch_moment / p.pitch_inertia,
                      *rates, *dx_ddot, *vrates, *z_u_ddot, t_m_dot, x[IX_TW_DOT], tw_ddot)


def body_accel(x: Any, p: ModelParams, mass: Any = None) -> Any:
    """Output z of eq 35: sprung-mass longitudinal acceleration (CasADi SX/MX)."""
    c, m_s = _table(p, mass)
    force = 0
    for i in range(4):
        defl = x[IX_DX.start + i] + x[IX_PITCH] * c["lever"][i]
        defl_dot = x[IX_DX_DOT.start + i] + x[IX_PITCH_DOT] * c["lever"][i]
        force = force + c["k_x"][i] * defl + c["c_x"][i] * defl_dot
    return (force - drag(x[IX_V], p)) / m_s


@functools.lru_cache(maxsize=16)
def _steady_solver(p: ModelParams) -> FloatArray:
    """Quasi-steady positions as q = Q @ [1, v^2, T]: the flat-road balance is affine.

    q = z_b, pitch, dx (4), z_u (4) and, with a compliant drivetrain, the half-shaft
    torque that makes the case accelerate with the wheels.
    """
    n = 11 if p.compliant else 10
    q = ca.SX.sym("q", n)
    v = ca.SX.sym("v")
    torque = ca.SX.sym("T")
    x = ca.vertcat(v, q[0], q[1], 0, 0, q[2:6], ca.DM.zeros(4), q[6:10], ca.DM.zeros(4), torque,
                   0, 0)
    xdot = _dynamics(x, torque, ca.DM.zeros(4), ca.DM.zeros(4), p, q[10] if p.compliant else None)
    res = ca.vertcat(xdot[IX_ZB_DOT], xdot[IX_PITCH_DOT], xdot[IX_DX_DOT], xdot[IX_ZU_DOT])
    if p.compliant:
        res = ca.vertcat(res, xdot[IX_TW_DOT])
    fn = ca.Function("steady_res", [q, v, torque], [res, ca.jacobian(res, q)])
    cols = []
    for v_i, t_i in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
        r, jac = fn(np.zeros(n), v_i, t_i)
        cols.append(-np.linalg.solve(np.array(jac), np.array(r).ravel()))
    return np.column_stack([cols[0], cols[1] - cols[0], cols[2] - cols[0]])


def steady_state(v: float, torque: float, params: ModelParams | None = None) -> FloatArray:
    """State at speed `v` on a flat road with motor torque `torque` applied and commanded.

    The suspension and bushings sit at the static equilibrium under the steady forces
    (load transfer included), all rates are zero and every mass shares the acceleration
    ``reference_accel(torque, v)`` (zero when the torque balances the resistances).
    """
    p = params or ModelParams()
    return np.array(_steady(_steady_solver(p).tolist(), v, torque, p))


def _steady(solver: list[list[float]], v: float, torque: float, p: ModelParams,
            twist: bool = True) -> list[float]:
    """`steady_state` as floats from the rows of the flat-road balance (`_steady_solver`);
    without `twist`, the compliant drivetrain's static twist is left at zero. In floats:
    a few dozen products, where numpy's per-call cost would be most of the work, and
    rounded the same on every CPU (a BLAS product may fuse multiply-adds)."""
    w = v * v
    q = [r0 + r1 * w + r2 * torque for r0, r1, r2 in solver]
    x = [0.0] * N_STATES
    x[IX_V] = v
    x[IX_ZB], x[IX_PITCH] = q[0], q[1]
    x[IX_DX] = q[2:6]
    x[IX_ZU] = q[6:10]
    x[IX_TM] = torque
    if p.compliant and twist:
        x[IX_TW] = twist_for(q[10], p)
    return x


def twist_for(shaft_torque: float, p: ModelParams) -> float:
    """The twist at rest that carries `shaft_torque` (eqs 19-22 inverted, bisection)."""
    lo, hi = -1.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _shaft_static(mid, p) > shaft_torque:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def _shaft_static(twist: float, p: ModelParams, rate: float = 0.0) -> float:
    """Eqs 19-22 in floats (`halfshaft_torque`)."""
    alpha, a_d, k = p.backlash_half, p.lash_shape, p.halfshaft_stiffness
    f1 = 0.5 * (1.0 + math.tanh(a_d * (twist - alpha)))
    f2 = 0.5 * (1.0 + math.tanh(-a_d * (twist + alpha)))
    return 2.0 * (k * (twist - alpha) * f1 + k * (twist + alpha) * f2
                  + p.halfshaft_damping * rate * (f1 + f2))


def advance_twist(twist: float, rate: float, torque: float, accel: float, dt: float,
                  p: ModelParams, substeps: int = 10, measured_rate: float | None = None,
                  gain_twist: float = 0.0, gain_rate: float = 0.0) -> tuple[float, float]:
    """The drivetrain's twist and rate after `dt` under motor torque `torque` with the
    wheels accelerating at `accel` (eqs 19-22 and 24-26, semi-implicit Euler).

    With `measured_rate`, an observer: the innovation (measured minus modelled rate)
    enters the rate's derivative with `gain_rate` [1/s] and the twist's with `gain_twist`
    (below 1: the error dynamics s^2 + (b + gain_rate) s + a (1 - gain_twist) are stable
    wherever the shaft carries torque; inside the lash the twist follows the measured rate).
    """
    h = dt / substeps
    j_c = case_inertia(p)
    drive = p.gear_ratio * p.efficiency * torque
    for _ in range(substeps):
        acc = (drive - _shaft_static(twist, p, rate)) / j_c - accel / p.radius_rear
        if measured_rate is None:
            rate += h * acc
            twist += h * rate
        else:
            innov = measured_rate - rate
            rate += h * (acc + gain_rate * innov)
            twist += h * (rate + gain_twist * (measured_rate - rate))
    return twist, rate


def suspension_travel(x: FloatArray, params: ModelParams | None = None) -> FloatArray:
    """Suspension travel per corner, compression positive: z_u - z_b at the corner."""
    pos = _corner_table(params or ModelParams())["x"]
    return np.asarray(x[IX_ZU] - (x[IX_ZB] - pos * x[IX_PITCH]), dtype=np.float64)


def with_suspension_travel(x: FloatArray, travel: FloatArray,
                           travel_rate: FloatArray | None = None,
                           params: ModelParams | None = None) -> FloatArray:
    """Copy of `x` whose hub heights (and rates) give the measured travel; body kept."""
    out = np.asarray(x, dtype=np.float64).tolist()
    _set_travel(out, _corner_table(params or ModelParams())["x"].tolist(), travel, travel_rate)
    return np.array(out)


def _set_travel(x: list[float], pos: list[float], travel: ArrayLike,
                travel_rate: ArrayLike | None) -> None:
    """Put the hubs of state `x` (floats; and their rates) where the measured travel
    says, in place; `pos`: the corners' positions ahead of the sprung centre of mass."""
    zb, pitch = x[IX_ZB], x[IX_PITCH]
    x[IX_ZU] = [zb - c * pitch + t for c, t in zip(pos, _floats(travel), strict=True)]
    if travel_rate is not None:
        zb, pitch = x[IX_ZB_DOT], x[IX_PITCH_DOT]
        x[IX_ZU_DOT] = [zb - c * pitch + r
                        for c, r in zip(pos, _floats(travel_rate), strict=True)]


def _floats(values: ArrayLike) -> list[float]:
    """Four corners' values as floats (a tuple of floats, the estimator's, as it is)."""
    if isinstance(values, tuple) and all(type(v) is float for v in values):
        return list(values)
    return cast(list[float], np.asarray(values, dtype=np.float64).tolist())


class StateBuilder:
    """The prediction model's state from what the bus measures, each cycle:
    ``with_suspension_travel(steady_state(v, torque, p, twist), travel, travel_rate, p)``
    with the model's constants looked up once (the cached lookups hash the whole
    parameter set on every call)."""

    def __init__(self, params: ModelParams) -> None:
        self.p = params
        self._solver = _steady_solver(params).tolist()
        self._pos = _corner_table(params)["x"].tolist()

    def state(self, v: float, torque: float, travel: ArrayLike, travel_rate: ArrayLike,
              twist: bool = True) -> FloatArray:
        """Steady state at speed `v` and motor torque `torque`, hubs at the measured
        suspension travel and rates (the body's rates are zero at steady state)."""
        x = _steady(self._solver, v, torque, self.p, twist)
        _set_travel(x, self._pos, travel, travel_rate)
        return np.array(x)
