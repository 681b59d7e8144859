"""The higher-fidelity longitudinal plant in CasADi SX (seed Section 3.1-3.2, eqs 5-27).

Degrees of freedom: sprung mass longitudinal, heave and pitch; per corner (FL, FR, RL, RR)
the unsprung mass longitudinal (bushing compliance, eq 13) and vertical (spring eq 6,
nonlinear damper eq 7, tyre radial and tangential spring-dampers on the enveloped road,
eqs 10-11, 17), wheel spin (eq 18) with a Magic-Formula slip force on a relaxed slip state
and a rolling-resistance moment (eq 15); rear drivetrain: motor torque first-order lag
(eq 27) on the delayed command, single reduction, open differential (eqs 23-26) and two
compliant half-shafts with smooth backlash (eqs 19-22); drag (eq 14).

Conventions: x forward, z up, pitch positive nose-up; vertical coordinates are deviations
from the static equilibrium; suspension travel is positive in compression; the bushing
deflection is hub minus body attachment, forward positive. Differences from the paper's
equations, all deliberate: (1) eq 20's f_a and f_b are swapped so that the spring only acts
outside the dead band (T_k = k(dtheta - alpha) f1 + k(dtheta + alpha) f2); the exp form of
eq 22 is written as the equal tanh form; (2) the radial force is the total (static plus
deflection) force, smoothly clamped at zero for wheel lift, so that F_r sin(beta) carries
the obstacle force, and the structure's resultant is normal to the effective surface
(the frictionless roller of Section 3.2: longitudinal component -F_z,struct tan(beta)), so
that a tyre deflection on a flat road gives no longitudinal force; (3) the body's pitch
moment takes the bushing forces at hub height and
the half-shaft torques as the drivetrain reaction (the motor is on the body); (4) no roll.

One compiled CasADi function advances `step_s` with `substeps` fixed RK4 steps (mapaccum
over the substeps), taking the delayed motor command and the road (w, tan beta per corner
at the start, middle and end of every substep) as a parameter array built in numpy.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from gateway.common.casadi_build import compiled
from gateway.common.envelope import ROAD_ROWS
from sim.params import PlantParams
from sim.road import EffectiveRoad

FloatArray = NDArray[np.float64]

# State layout.
XB, VXB, ZB, VZB, PITCH, WPITCH = range(6)
XR, VXU, ZU, VZU, OMEGA, SLIP, ANGLE = (6 + 4 * k for k in range(7))
OM_DF, DOM_S, TWIST_L, TWIST_R, TM = range(34, 39)
N_STATES = 39
CORNERS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class Constants:
    """Per-corner arrays and scalars derived from the parameters (no new numbers)."""

    lx: FloatArray
    radius: FloatArray
    m_u: FloatArray
    j_w: FloatArray
    k_z: FloatArray
    k_x: FloatArray
    c_x: FloatArray
    tan_anti: FloatArray
    k_r: FloatArray
    fz0: FloatArray
    damper: FloatArray  # rows a1, b1, c1, d1, b2, c2, d2
    j_eq1: float
    j_eq2: float
    d_j: float
    m_eff: float


def constants(p: PlantParams) -> Constants:
    """Derive per-corner values (front, front, rear, rear) and eq 26 inertias."""
    g = p.geometry
    fr = np.array([0, 0, 1, 1])

    def pick(front: float, rear: float) -> FloatArray:
        return np.where(fr == 0, front, rear).astype(np.float64)

    s = p.suspension
    rows = []
    for ax in (s.front, s.front, s.rear, s.rear):
        d = ax.damper
        a1 = -d.b1 * math.atan(d.d1) - d.b2 * math.atan(d.d2)
        rows.append([a1, d.b1, d.c1, d.d1, d.b2, d.c2, d.d2])
    grav = p.resistance.gravity_m_s2
    m = p.mass.total_kg
    fz_front = 0.5 * m * grav * g.cg_to_rear_m / g.wheelbase_m
    fz_rear = 0.5 * m * grav * g.cg_to_front_m / g.wheelbase_m
    dt = p.drivetrain
    j_mgd = dt.motor_inertia_kgm2 * dt.gear_ratio**2 + dt.gear_case_inertia_kgm2
    j_hs = dt.halfshaft_inertia_left_kgm2 + dt.halfshaft_inertia_right_kgm2
    j_eq1 = j_mgd + 2.0 * dt.side_gear_inertia_kgm2 + j_hs / 2.0
    j_eq2 = dt.side_gear_inertia_kgm2 + j_hs / 4.0 + dt.planet_ratio**2 * dt.planet_inertia_kgm2
    w = p.wheels
    radius = pick(w.radius_front_m, w.radius_rear_m)
    j_w = pick(w.spin_inertia_front_kgm2, w.spin_inertia_rear_kgm2)
    m_eff = m + float(np.sum(j_w / radius**2)) + j_eq1 / w.radius_rear_m**2
    return Constants(
        lx=pick(g.cg_to_front_m, -g.cg_to_rear_m), radius=radius,
        m_u=pick(p.mass.unsprung_front_kg, p.mass.unsprung_rear_kg), j_w=j_w,
        k_z=pick(s.front.stiffness_n_m, s.rear.stiffness_n_m),
        k_x=pick(s.front.bushing_stiffness_n_m, s.rear.bushing_stiffness_n_m),
        c_x=pick(s.front.bushing_damping_ns_m, s.rear.bushing_damping_ns_m),
        tan_anti=np.tan(np.radians(pick(s.front.anti_angle_deg, s.rear.anti_angle_deg))),
        k_r=pick(p.tyre.radial_stiffness_front_n_m, p.tyre.radial_stiffness_rear_n_m),
        fz0=pick(fz_front, fz_rear), damper=np.array(rows).T,
        j_eq1=j_eq1, j_eq2=j_eq2,
        d_j=dt.halfshaft_inertia_right_kgm2 - dt.halfshaft_inertia_left_kgm2, m_eff=m_eff)


def resistance_force(p: PlantParams, speed: FloatArray | float) -> FloatArray:
    """Drag (eq 14) plus rolling resistance (eq 15) of the whole vehicle, forward motion."""
    r = p.resistance
    v = np.asarray(speed, dtype=np.float64)
    drag = 0.5 * r.air_density_kg_m3 * r.cda_m2 * v * v
    roll = (r.rolling_f0 + r.rolling_f2_s2_m2 * v * v) * p.mass.total_kg * r.gravity_m_s2
    out: FloatArray = drag + roll
    return out


def reference_accel(p: PlantParams, torque_nm: FloatArray | float,
                    speed: FloatArray | float) -> FloatArray:
    """Flat-road acceleration of the rigid vehicle (eq 37, with the drivetrain inertia)."""
    d = p.drivetrain
    drive = d.gear_ratio * d.efficiency * np.asarray(torque_nm) / p.wheels.radius_rear_m
    out: FloatArray = (drive - resistance_force(p, speed)) / constants(p).m_eff
    return out


def smooth_pos(x: ca.SX, eps: float) -> ca.SX:
    """Smooth max(0, x)."""
    return 0.5 * (x + ca.sqrt(x * x + eps * eps))


def halfshaft_torque(twist: ca.SX, rate: ca.SX, p: PlantParams) -> ca.SX:
    """Eqs 19-22: stiffness and damping torque with the smooth backlash dead band."""
    d = p.drivetrain
    alpha, a_d = p.backlash_half_rad, d.backlash_shape_per_rad
    f1 = 0.5 * (1.0 + ca.tanh(a_d * (twist - alpha)))   # drive flank engaged
    f2 = 0.5 * (1.0 + ca.tanh(-a_d * (twist + alpha)))  # coast flank engaged
    k, c = d.halfshaft_stiffness_nm_rad, d.halfshaft_damping_nms_rad
    return k * (twist - alpha) * f1 + k * (twist + alpha) * f2 + c * rate * (f1 + f2)


def magic_formula(kappa: ca.SX, f_z: ca.SX, p: PlantParams) -> ca.SX:
    """Longitudinal tyre force on the transient slip, zero slip angle (Pacejka form)."""
    t = p.tyre
    bk = t.mf_b * kappa
    return f_z * t.mf_d * ca.sin(t.mf_c * ca.atan(bk - t.mf_e * (bk - ca.atan(bk))))


def differential_accels(t_case: Any, t_left: Any, t_right: Any, j_eq1: float, j_eq2: float,
                        d_j: float) -> tuple[Any, Any]:
    """Eqs 24-25: case and side-gear-difference accelerations of the open differential."""
    den = 8.0 * j_eq1 * j_eq2 - d_j * d_j
    tl, tr = t_left, t_right
    dom_df = (4 * j_eq2 * t_case - 4 * j_eq2 * (tl + tr) + d_j * tr - d_j * tl) * 2.0 / den
    dom_s = (-2 * j_eq1 * tr + 2 * j_eq1 * tl - d_j * t_case + d_j * (tl + tr)) * 4.0 / den
    return dom_df, dom_s


def chassis_dynamics(x: ca.SX, w: ca.SX, tb: ca.SX, wheel_torque: list[Any], p: PlantParams,
                     dx: list[Any]) -> tuple[Any, Any]:
    """Body and corners: fills `dx` for states 0-33 and returns (a_x, a_z) of the body.

    Sprung mass longitudinal, heave and pitch (eqs 5, 12, 14); per corner the suspension
    (eqs 6-7, 9), bushing (eq 13), tyre on the enveloped road (eqs 10-11, 17) and wheel
    spin (eq 18) under `wheel_torque[k]`, whose reaction acts on the body's pitch. Shared
    by the quadricycle plant and the SUV layouts (`sim.suv`).
    """
    c = constants(p)
    t, r = p.tyre, p.resistance
    vxb, vzb, pitch, wpitch = x[VXB], x[VZB], x[PITCH], x[WPITCH]
    fz0s = [float(0.5 * (f + math.hypot(f, t.contact_smoothing_n))) for f in c.fz0]
    f_roll = r.rolling_f0 + r.rolling_f2_s2_m2 * vxb * vxb
    sum_bush = sum_up = moment = ca.SX(0)
    for k in range(4):
        lx, rad = float(c.lx[k]), float(c.radius[k])
        a1, b1, c1, d1, b2, c2, d2 = (float(v) for v in c.damper[:, k])
        zu, vzu, vxu = x[ZU + k], x[VZU + k], x[VXU + k]
        travel_rate = vzu - (vzb + lx * wpitch)
        v_ext = -travel_rate
        f_damp = a1 + b1 * ca.atan(c1 * v_ext + d1) + b2 * ca.atan(c2 * v_ext + d2)  # eq 7
        f_up = c.k_z[k] * (zu - x[ZB] - lx * pitch) - f_damp                        # eq 6
        f_bush = c.k_x[k] * x[XR + k] + c.c_x[k] * (vxu - vxb)                      # eq 13
        f_ap = float(c.tan_anti[k]) * f_bush                                        # eq 9
        w_dot = tb[k] * vxu
        defl, defl_rate = w[k] - zu, w_dot - vzu
        f_r = smooth_pos(c.fz0[k] + c.k_r[k] * defl + t.radial_damping_ns_m * defl_rate,
                         t.contact_smoothing_n)                                      # eq 11
        f_t = t.tangential_stiffness_n_m * defl + t.tangential_damping_ns_m * defl_rate
        cosb = 1.0 / ca.sqrt(1.0 + tb[k] * tb[k])
        sinb = tb[k] * cosb
        f_x = magic_formula(x[SLIP + k] / t.relaxation_length_m, f_r, p)
        f_struct = f_r * cosb - f_t * sinb             # eq 11: vertical structure force
        f_road_x = -f_struct * tb[k] + f_x * cosb      # eq 17: structure normal to surface
        f_road_z = f_struct + f_x * sinb               # eq 10
        dx[XR + k] = vxu - vxb
        dx[VXU + k] = (f_road_x - f_bush) / c.m_u[k]
        dx[ZU + k] = vzu
        dx[VZU + k] = (f_road_z - fz0s[k] - f_up - f_ap) / c.m_u[k]
        om = x[OMEGA + k]
        m_roll = f_roll * f_r * rad * ca.tanh(om * rad / r.rolling_speed_eps_m_s)
        dx[OMEGA + k] = (wheel_torque[k] - f_x * rad - m_roll) / c.j_w[k]            # eq 18
        v_relax = ca.sqrt(vxu * vxu + t.low_speed_m_s**2)
        dx[SLIP + k] = (om * rad - vxu) - v_relax * x[SLIP + k] / t.relaxation_length_m
        dx[ANGLE + k] = om
        sum_bush += f_bush
        sum_up += f_up + f_ap
        moment += lx * (f_up + f_ap) + (p.mass.cg_height_m - rad) * f_bush
    drive_reaction = wheel_torque[0] + wheel_torque[1] + wheel_torque[2] + wheel_torque[3]
    moment += drive_reaction
    f_drag = 0.5 * r.air_density_kg_m3 * r.cda_m2 * vxb * ca.fabs(vxb)               # eq 14
    axb = (sum_bush - f_drag) / p.sprung_kg                                            # eq 12
    azb = sum_up / p.sprung_kg                                                         # eq 5
    dx[XB], dx[VXB], dx[ZB], dx[VZB] = vxb, axb, vzb, azb
    dx[PITCH], dx[WPITCH] = wpitch, moment / p.mass.pitch_inertia_kgm2
    return axb, azb


def build_ode(p: PlantParams) -> ca.Function:
    """dx/dt = f(x, u), u = [delayed command, w[4], tan_beta[4]]; also the accelerations."""
    c = constants(p)
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", 9)
    cmd, w, tb = u[0], u[1:5], u[5:9]
    dt = p.drivetrain
    dx = [ca.SX(0)] * N_STATES
    om_s = [x[OM_DF] - 0.5 * x[DOM_S], x[OM_DF] + 0.5 * x[DOM_S]]
    t_hs = []
    for side, tw_i in enumerate((TWIST_L, TWIST_R)):
        rate = om_s[side] - x[OMEGA + 2 + side]
        dx[tw_i] = rate
        t_hs.append(halfshaft_torque(x[tw_i], rate, p))
    axb, azb = chassis_dynamics(x, w, tb, [0.0, 0.0, *t_hs], p, dx)
    t_case = dt.gear_ratio * dt.efficiency * x[TM]
    dx[OM_DF], dx[DOM_S] = differential_accels(t_case, t_hs[0], t_hs[1], c.j_eq1, c.j_eq2,
                                               c.d_j)                              # eqs 24-25
    dx[TM] = (cmd - x[TM]) / p.inverter.lag_s                                          # eq 27
    return ca.Function("quadgw_plant_ode", [x, u], [ca.vertcat(*dx), ca.vertcat(axb, azb)],
                       ["x", "u"], ["xdot", "acc"])


@functools.lru_cache(maxsize=32)
def _ode_of(p: PlantParams) -> ca.Function:
    """`build_ode(p)`, once per process for each plant (`Vehicle.reset` evaluates it)."""
    return build_ode(p)


def build_step(p: PlantParams) -> ca.Function:
    """(x0[39], cmd[1 x N], road[8 x 2N+1]) -> (X[39 x N] after each substep, acc[2] at the end).

    `cmd[k]` is the delayed motor command over substep k; `road` holds w (rows 0-3) and
    tan(beta) (rows 4-7) of FL, FR, RL, RR at the start, middle and end of each substep.
    """
    return substep_function(build_ode(p), N_STATES, 1, p, "quadgw_plant")


def substep_function(ode: ca.Function, n_states: int, n_cmd: int, p: PlantParams,
                     name: str) -> ca.Function:
    """One plant step of `integration.substeps` RK4 substeps of `ode` (x, [cmd, w, tan_beta]).

    (x0, cmd[n_cmd x N], road[8 x 2N+1]) -> (X after each substep, acc at the end): the
    commands are held over each substep, the road is taken at its start, middle and end.
    Shared by the quadricycle plant and the SUV layouts (`sim.suv`).
    """
    n = p.integration.substeps
    h = p.integration.step_s / n
    x = ca.SX.sym("x", n_states)
    q = ca.SX.sym("q", n_cmd + 24)
    cmd = q[:n_cmd]
    road = [q[n_cmd + ROAD_ROWS * i:n_cmd + ROAD_ROWS * (i + 1)] for i in range(3)]
    k1 = ode(x, ca.vertcat(cmd, road[0]))[0]
    k2 = ode(x + 0.5 * h * k1, ca.vertcat(cmd, road[1]))[0]
    k3 = ode(x + 0.5 * h * k2, ca.vertcat(cmd, road[1]))[0]
    k4 = ode(x + h * k3, ca.vertcat(cmd, road[2]))[0]
    rk4 = ca.Function(f"{name}_rk4", [x, q], [x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])
    acc = rk4.mapaccum(f"{name}_substeps", n)
    x0 = ca.MX.sym("x0", n_states)
    cmds = ca.MX.sym("cmd", n_cmd, n)
    rd = ca.MX.sym("road", ROAD_ROWS, 2 * n + 1)
    cols = [ca.vertcat(cmds[:, k], rd[:, 2 * k], rd[:, 2 * k + 1], rd[:, 2 * k + 2])
            for k in range(n)]
    traj = acc(x0, ca.horzcat(*cols))
    _, a_end = ode(traj[:, n - 1], ca.vertcat(cmds[:, n - 1], rd[:, 2 * n]))
    return ca.Function(f"{name}_step", [x0, cmds, rd], [traj, a_end],
                       ["x0", "cmd", "road"], ["X", "acc"])


def _bisect(fn: ca.Function, target: FloatArray, lo: FloatArray, hi: FloatArray,
            iterations: int = 80) -> FloatArray:
    """Vectorised bisection of the increasing `fn(x) = target` on [lo, hi]."""
    lo, hi = lo.copy(), hi.copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        above = np.asarray(fn(mid)).ravel() > target
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return np.asarray(0.5 * (lo + hi), dtype=np.float64)


def chassis_state(p: PlantParams, station_m: float, speed_m_s: float, accel: float,
                  drive: FloatArray, slip_bound: float) -> FloatArray:
    """States 0-33 (body and corners) of a quasi-static run on a flat road.

    The vehicle at `speed_m_s` accelerating at `accel` with drive torque `drive[k]` on
    each wheel: the forces each body needs to follow it, the heave/pitch/hub load
    transfer (a 6x6 linear solve, iterated with the rolling resistance), and the slip that
    gives each tyre its force (Magic Formula inverted within +-`slip_bound`). Shared by the
    quadricycle's and the SUV's `initial_state`.
    """
    c = constants(p)
    r, t = p.resistance, p.tyre
    v = speed_m_s
    f_roll = (r.rolling_f0 + r.rolling_f2_s2_m2 * v * v) * math.tanh(v / r.rolling_speed_eps_m_s)
    f_z = c.fz0.copy()
    for _ in range(4):  # rolling resistance <-> load transfer, converges at once
        f_x = (drive - f_roll * f_z * c.radius - c.j_w * accel / c.radius) / c.radius
        f_bush = f_x - c.m_u * accel
        sol = _vertical_statics(p, c, f_bush, float(np.sum(drive)))
        f_z = c.fz0 - c.k_r * sol[2:]
    x = np.zeros(OM_DF)
    x[XB], x[VXB] = station_m, v
    x[ZB], x[PITCH] = sol[0], sol[1]
    x[ZU:ZU + 4] = sol[2:]
    x[XR:XR + 4] = f_bush / c.k_x
    x[VXU:VXU + 4] = v
    kap4 = ca.SX.sym("kappa", 4)
    mf = ca.Function("mf4", [kap4], [magic_formula(kap4, ca.SX(ca.DM(f_z)), p)])
    kappa = _bisect(mf, f_x, np.full(4, -slip_bound), np.full(4, slip_bound))
    x[SLIP:SLIP + 4] = t.relaxation_length_m * kappa
    x[OMEGA:OMEGA + 4] = (v + math.hypot(v, t.low_speed_m_s) * kappa) / c.radius
    return x


def initial_state(p: PlantParams, station_m: float, speed_m_s: float,
                  torque_nm: float) -> FloatArray:
    """Quasi-static state at `speed_m_s` under motor torque `torque_nm` on a flat road.

    Rigid-vehicle acceleration first (eq 37 with the drivetrain inertia), then the forces
    each body needs to follow it, the heave/pitch/hub load transfer (a 6x6 linear solve),
    the slip that gives each tyre force (Magic Formula inverted) and the half-shaft twist
    (eqs 19-22 inverted), so that a run starts without a start-up transient. A fresh
    array; the solve (tens of milliseconds, interpreted bisections) is made once per process for
    each start (the runs of a study or of the tests share their scenarios' starts).
    """
    return _initial_state(p, float(station_m), float(speed_m_s), float(torque_nm)).copy()


@functools.lru_cache(maxsize=256)
def _initial_state(p: PlantParams, station_m: float, speed_m_s: float,
                   torque_nm: float) -> FloatArray:
    """`initial_state`, cached (read only: callers get copies)."""
    c = constants(p)
    r, dt = p.resistance, p.drivetrain
    grav, v = r.gravity_m_s2, speed_m_s
    moving = math.tanh(v / r.rolling_speed_eps_m_s)
    f_roll = (r.rolling_f0 + r.rolling_f2_s2_m2 * v * v) * moving
    f_drag = 0.5 * r.air_density_kg_m3 * r.cda_m2 * v * abs(v)
    t_case = dt.gear_ratio * dt.efficiency * torque_nm
    rr = p.wheels.radius_rear_m
    accel = (t_case / rr - f_drag - f_roll * p.mass.total_kg * grav) / c.m_eff
    t_hs_side = 0.5 * (t_case - c.j_eq1 * accel / rr)
    drive = np.array([0.0, 0.0, t_hs_side, t_hs_side])
    kap = ca.SX.sym("kappa")
    ratio = ca.Function("mf1", [kap], [magic_formula(kap, ca.SX(1.0), p)])
    grid = np.linspace(0.0, 1.0, 2001)[None, :]
    k_peak = float(grid[0, int(np.argmax(np.asarray(ratio(grid)).ravel()))])
    x = np.zeros(N_STATES)
    x[:OM_DF] = chassis_state(p, station_m, v, accel, drive, k_peak)
    x[OM_DF] = 0.5 * (x[OMEGA + 2] + x[OMEGA + 3])
    tw = ca.SX.sym("tw")
    t_k = ca.Function("tk", [tw], [halfshaft_torque(tw, ca.SX(0), p)])
    alpha, k_hs = p.backlash_half_rad, dt.halfshaft_stiffness_nm_rad
    span = abs(t_hs_side) / k_hs + 10.0 / dt.backlash_shape_per_rad
    if t_hs_side > 0.0:
        twist = float(_bisect(t_k, np.array([t_hs_side]), np.array([alpha]),
                              np.array([alpha + span]))[0])
    elif t_hs_side < 0.0:
        twist = float(_bisect(t_k, np.array([t_hs_side]), np.array([-alpha - span]),
                              np.array([-alpha]))[0])
    else:
        twist = 0.0
    x[TWIST_L] = x[TWIST_R] = twist
    x[TM] = torque_nm
    x.setflags(write=False)
    return x


def _vertical_statics(p: PlantParams, c: Constants, f_bush: FloatArray,
                      reaction: float) -> FloatArray:
    """zb, pitch, zu[4] balancing body heave, pitch and each hub (eqs 5, 6, 9, 10)."""
    f_ap = c.tan_anti * f_bush
    a_mat = np.zeros((6, 6))
    rhs = np.zeros(6)
    for k in range(4):  # f_up = k_z (zu - zb - lx pitch)
        row = c.k_z[k] * np.array([-1.0, -c.lx[k], 1.0])
        a_mat[0, [0, 1, 2 + k]] += row
        a_mat[1, [0, 1, 2 + k]] += c.lx[k] * row
        a_mat[2 + k, [0, 1]] = c.k_z[k] * np.array([1.0, c.lx[k]])
        a_mat[2 + k, 2 + k] = -c.k_z[k] - c.k_r[k]
        rhs[2 + k] = f_ap[k]
    rhs[0] = -float(np.sum(f_ap))
    rhs[1] = -float(np.sum(c.lx * f_ap + (p.mass.cg_height_m - c.radius) * f_bush)) - reaction
    return np.asarray(np.linalg.solve(a_mat, rhs), dtype=np.float64)


@functools.lru_cache(maxsize=32)
def compiled_step(build: Callable[[PlantParams], ca.Function], params: PlantParams,
                  cache_dir: Path | None = None) -> ca.Function:
    """`build(params)` compiled (`gateway.common.casadi_build.compiled`), once per process
    for each plant: a study's cells and the tests build the same plant many times, and the
    symbolic build and the code generation behind the compiled cache's key cost 30-40 ms
    a plant (its ODE, `_ode_of`, 15 ms more): about a lockstep run's first simulated
    second."""
    return compiled(build(params), cache_dir=cache_dir, enable=params.integration.compile)


class StepDriver:
    """Numpy-side driver of a compiled step: road sampling, state buffers, outputs.

    The step is evaluated through a CasADi FunctionBuffer bound to preallocated numpy
    arrays, so one call costs the compiled arithmetic and little else. `build(params)`
    gives the step, which takes (state, `n_cmd` commands per substep, road) and returns
    (trajectory, acceleration), built once per process (`compiled_step`);
    shared by `Vehicle` and the SUV plant (`sim.suv.SuvVehicle`).
    """

    def __init__(self, params: PlantParams, road: EffectiveRoad, state: FloatArray,
                 build: Callable[[PlantParams], ca.Function], n_cmd: int,
                 cache_dir: Path | None = None) -> None:
        self.params = params
        self.road = road
        self.consts = constants(params)
        self.n_sub = n = params.integration.substeps
        self.dt = params.integration.step_s
        self._fn = compiled_step(build, params, cache_dir)
        self._tau: FloatArray = np.arange(2 * n + 1, dtype=np.float64) * (0.5 * self.dt / n)
        self._x = np.array(state, dtype=np.float64)
        self._cmd = np.zeros(n_cmd * n)
        self._road = np.zeros(ROAD_ROWS * (2 * n + 1))
        self._traj = np.tile(self._x, n)
        self._acc = np.zeros(2)
        buf: Any
        buf, self._eval = self._fn.buffer()
        for i, arr in enumerate((self._x, self._cmd, self._road)):
            buf.set_arg(i, arr.data)
        buf.set_res(0, self._traj.data)
        buf.set_res(1, self._acc.data)
        self._buf = buf
        self._road_view = self._road.reshape((ROAD_ROWS, 2 * n + 1), order="F")
        self.traj = self._traj.reshape((self._x.size, n), order="F")

    @property
    def x(self) -> FloatArray:
        """Current state (updated in place by `step`; do not modify)."""
        return self._x

    @property
    def accel(self) -> FloatArray:
        """Body longitudinal and vertical acceleration at the end of the last step."""
        return self._acc

    def wheel_stations(self) -> FloatArray:
        """Longitudinal road position of the four contact points."""
        return self.wheel_stations_of(self._x)

    def wheel_stations_of(self, x: FloatArray) -> FloatArray:
        """Contact-point stations of state `x`."""
        out: FloatArray = x[XB] + self.consts.lx + x[XR:XR + 4]
        return out

    def _advance(self, what: str) -> None:
        """Sample the road under the wheels, evaluate the step (commands already set)."""
        x = self._x
        self.road.sample_path_into(self.wheel_stations_of(x), x[VXU:VXU + 4], self._tau,
                                   self._road_view)
        self._eval()
        if self._buf.ret() != 0:
            raise RuntimeError(f"{what} step evaluation failed")
        x[:] = self.traj[:, -1]
        if not math.isfinite(x[VXB]):
            raise FloatingPointError(f"{what} state is not finite")


class Vehicle(StepDriver):
    """The quadricycle's plant: `StepDriver` on the rear-drive step of this module."""

    def __init__(self, params: PlantParams, road: EffectiveRoad, state: FloatArray,
                 cache_dir: Path | None = None) -> None:
        if params.drivetrain.layout != "rear-central":
            raise ValueError(f"sim.vehicle drives the rear-central layout, not "
                             f"{params.drivetrain.layout!r} (see sim.suv)")
        super().__init__(params, road, state, build_step, 1, cache_dir)
        self._ode = _ode_of(params)
        self._lx: list[float] = self.consts.lx.tolist()
        self.reset(state)

    def reset(self, state: FloatArray) -> None:
        """Set the state (and the outputs that go with it) without rebuilding the step."""
        self._x[:] = state
        self.traj[:] = self._x[:, None]
        w0, tb0 = self.road.sample(self.wheel_stations_of(self._x)[:, None])
        u0 = np.concatenate(([self._x[TM]], w0[:, 0], tb0[:, 0]))
        self._acc[:] = np.asarray(self._ode(self._x, u0)[1], dtype=np.float64).ravel()

    def step(self, command: FloatArray) -> None:
        """Advance one step; `command[k]` is the delayed motor command over substep k."""
        self._cmd[:] = command
        self._advance("plant")

    def suspension_travel(self) -> list[float]:
        """Travel of each corner from static, compression positive (m; FL, FR, RL, RR, in
        floats: four values, where numpy's per-call cost is most of the work)."""
        x = self._x
        zb, pitch = float(x[ZB]), float(x[PITCH])
        return [zu - (zb + lx * pitch)
                for zu, lx in zip(x[ZU:ZU + 4].tolist(), self._lx, strict=True)]
