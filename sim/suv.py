"""The paper's four-wheel-drive SUV plant in its three layouts (Stano et al. 2024, Table 1).

Body and corners are those of `sim.vehicle` (same states 0-33, conventions and deliberate
differences: eqs 5-18 with the relaxed Magic-Formula slip, the enveloped road, no roll);
both axles are driven, with the 50:50 torque split of Section 2.1, by one of the layouts
of Section 2.2 / Fig. 2 (`drivetrain.layout` in the preset):

* ``in-wheel`` (eq 33): a motor in each wheel, torque lag eq 27 straight on the wheel;
  Table 1's J_u,y and m_u already contain the rotor and the motor mass (1.60 = 1.39 +
  0.21 kg m^2, 65 = 30 + 35 kg). States 34-37: motor torque FL, FR, RL, RR.
* ``4-on-board`` (eq 32): a motor per corner on the body, gear i_t, one compliant
  half-shaft with the smooth backlash of eqs 19-22 per corner. States 34-37 gear output
  speed, 38-41 twist (output minus wheel angle), 42-45 motor torque.
* ``2-on-board`` (eqs 19-27): a motor per axle, gear i_t, open differential (eqs 23-26),
  two half-shafts. States 34 + 5 j .. 38 + 5 j for axle j (front 0, rear 1): case speed,
  side-gear speed difference, twist left, twist right, motor torque.

Torques, gear and motor inertia in the preset are per motor. The drive reaction (half-
shaft torque, or the in-wheel stator torque through the suspension links) acts on the
body's pitch. No pure delay: the paper's simulations neglect it (Section 4.1). Used by
the offline paper study only; the CAN plant (`sim.node`) is the quadricycle's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from sim import vehicle as veh
from sim.params import PlantParams
from sim.road import EffectiveRoad

FloatArray = NDArray[np.float64]
SUV_LAYOUTS = ("in-wheel", "4-on-board", "2-on-board")
BASE = 34  # first drivetrain state (after the body and the four corners of sim.vehicle)


@dataclass(frozen=True)
class Layout:
    """State indices of one drivetrain layout."""

    name: str
    n_states: int
    n_motors: int
    motor_of_corner: tuple[int, int, int, int]  # which motor drives each corner
    tm: tuple[int, ...]  # motor torque state per motor


def layout_of(p: PlantParams) -> Layout:
    """The state layout of `p.drivetrain.layout` (ValueError for the quadricycle's)."""
    name = p.drivetrain.layout
    if name == "in-wheel":
        return Layout(name, BASE + 4, 4, (0, 1, 2, 3), tuple(range(BASE, BASE + 4)))
    if name == "4-on-board":
        return Layout(name, BASE + 12, 4, (0, 1, 2, 3), tuple(range(BASE + 8, BASE + 12)))
    if name == "2-on-board":
        return Layout(name, BASE + 10, 2, (0, 0, 1, 1), (BASE + 4, BASE + 9))
    raise ValueError(f"sim.suv: layout {name!r} is not an SUV layout {SUV_LAYOUTS}")


@dataclass(frozen=True)
class Drive:
    """Drivetrain inertias: `j_out` at the gear output (4-on-board), eq 26 per axle."""

    j_out: float
    j_eq1: float
    j_eq2: float
    d_j: float
    wheel_side: float  # rotating inertia reflected to each wheel's spin [kg m^2]


def drive_constants(p: PlantParams) -> Drive:
    """Gear-output inertia (eq 32's J_eq) and the eq 26 inertias of one differential."""
    d = p.drivetrain
    j_out = d.motor_inertia_kgm2 * d.gear_ratio**2 + d.gear_case_inertia_kgm2
    j_hs = d.halfshaft_inertia_left_kgm2 + d.halfshaft_inertia_right_kgm2
    j_eq1 = j_out + 2.0 * d.side_gear_inertia_kgm2 + j_hs / 2.0
    j_eq2 = d.side_gear_inertia_kgm2 + j_hs / 4.0 + d.planet_ratio**2 * d.planet_inertia_kgm2
    side = {"in-wheel": 0.0, "4-on-board": j_out, "2-on-board": j_eq1 / 2.0}[d.layout]
    return Drive(j_out, j_eq1, j_eq2,
                 d.halfshaft_inertia_right_kgm2 - d.halfshaft_inertia_left_kgm2, side)


def equivalent_mass(p: PlantParams) -> float:
    """Denominator of eq 37: mass plus every rotating inertia reflected to the road."""
    c, dr = veh.constants(p), drive_constants(p)
    return float(p.mass.total_kg + np.sum((c.j_w + dr.wheel_side) / c.radius**2))


def wheel_torque_gain(p: PlantParams) -> float:
    """Wheel torque per N m of motor torque at each driven corner (i_t eta_t, split)."""
    d = p.drivetrain
    return {"in-wheel": 1.0, "4-on-board": d.gear_ratio * d.efficiency,
            "2-on-board": 0.5 * d.gear_ratio * d.efficiency}[d.layout]


def reference_accel(p: PlantParams, torque_nm: float, speed: FloatArray | float) -> FloatArray:
    """Eq 37: flat-road acceleration with every motor at `torque_nm` (radii taken equal)."""
    layout_of(p)
    force = float(np.sum(wheel_torque_gain(p) * torque_nm / veh.constants(p).radius))
    out: FloatArray = (force - veh.resistance_force(p, speed)) / equivalent_mass(p)
    return out


def build_ode(p: PlantParams) -> ca.Function:
    """dx/dt = f(x, u), u = [motor commands, w[4], tan_beta[4]]; also the accelerations."""
    lay = layout_of(p)
    dr, d = drive_constants(p), p.drivetrain
    x = ca.SX.sym("x", lay.n_states)
    u = ca.SX.sym("u", lay.n_motors + 8)
    cmd, w, tb = u[:lay.n_motors], u[lay.n_motors:lay.n_motors + 4], u[lay.n_motors + 4:]
    dx = [ca.SX(0)] * lay.n_states
    gain = d.gear_ratio * d.efficiency
    wheel_t: list[Any] = []  # drive torque on each wheel (eqs 19-22 or eq 33)
    if lay.name == "in-wheel":
        wheel_t = [x[lay.tm[k]] for k in range(4)]
    elif lay.name == "4-on-board":
        for k in range(4):
            om_s, tw, tm = BASE + k, BASE + 4 + k, lay.tm[k]
            rate = x[om_s] - x[veh.OMEGA + k]
            dx[tw] = rate
            t_shaft = veh.halfshaft_torque(x[tw], rate, p)
            dx[om_s] = (gain * x[tm] - t_shaft) / dr.j_out                         # eq 32
            wheel_t.append(t_shaft)
    else:
        for ax in range(2):
            om_df, dom, tw_l, tw_r, tm = (BASE + 5 * ax + i for i in range(5))
            sides = [x[om_df] - 0.5 * x[dom], x[om_df] + 0.5 * x[dom]]              # eq 23
            t_hs = []
            for s, tw_i in enumerate((tw_l, tw_r)):
                rate = sides[s] - x[veh.OMEGA + 2 * ax + s]
                dx[tw_i] = rate
                t_hs.append(veh.halfshaft_torque(x[tw_i], rate, p))                 # eqs 19-22
            dx[om_df], dx[dom] = veh.differential_accels(gain * x[tm], t_hs[0], t_hs[1],
                                                         dr.j_eq1, dr.j_eq2, dr.d_j)  # 24-25
            wheel_t += t_hs
    for m in range(lay.n_motors):
        dx[lay.tm[m]] = (cmd[m] - x[lay.tm[m]]) / p.inverter.lag_s                  # eq 27
    axb, azb = veh.chassis_dynamics(x, w, tb, wheel_t, p, dx)  # eqs 5-18
    return ca.Function("quadgw_suv_ode", [x, u], [ca.vertcat(*dx), ca.vertcat(axb, azb)],
                       ["x", "u"], ["xdot", "acc"])


def build_step(p: PlantParams) -> ca.Function:
    """(x0, cmd[n_motors x N], road[8 x 2N+1]) -> (X after each substep, acc at the end)."""
    lay = layout_of(p)
    return veh.substep_function(build_ode(p), lay.n_states, lay.n_motors, p, "quadgw_suv")


def initial_state(p: PlantParams, station_m: float, speed_m_s: float,
                  torque_nm: float) -> FloatArray:
    """Quasi-static state at `speed_m_s` with every motor at `torque_nm` on a flat road.

    As `sim.vehicle.initial_state`: rigid-vehicle acceleration (eq 37), the drive torque
    each wheel gets after accelerating its drivetrain, load transfer, slip and twist.
    """
    lay = layout_of(p)
    c, dr = veh.constants(p), drive_constants(p)
    accel = float(reference_accel(p, torque_nm, speed_m_s))
    drive = wheel_torque_gain(p) * torque_nm - dr.wheel_side * accel / c.radius
    x = np.zeros(lay.n_states)
    x[:BASE] = veh.chassis_state(p, station_m, speed_m_s, accel, drive, 0.05)
    omega = x[veh.OMEGA:veh.OMEGA + 4]
    twist = _static_twist(p, drive)
    if lay.name == "4-on-board":
        x[BASE:BASE + 4] = omega
        x[BASE + 4:BASE + 8] = twist
    elif lay.name == "2-on-board":
        for ax in range(2):
            x[BASE + 5 * ax] = 0.5 * (omega[2 * ax] + omega[2 * ax + 1])
            x[BASE + 5 * ax + 2:BASE + 5 * ax + 4] = twist[2 * ax:2 * ax + 2]
    x[list(lay.tm)] = torque_nm
    return x


def _static_twist(p: PlantParams, torque: FloatArray) -> FloatArray:
    """Half-shaft twist carrying `torque` at rest (eqs 19-22 inverted; 0 for no torque)."""
    tw = ca.SX.sym("tw", 4)
    fn = ca.Function("tk4", [tw], [veh.halfshaft_torque(tw, ca.SX.zeros(4), p)])
    d = p.drivetrain
    span = float(np.max(np.abs(torque))) / d.halfshaft_stiffness_nm_rad + p.backlash_half_rad
    span += 10.0 / d.backlash_shape_per_rad
    out = veh._bisect(fn, torque, np.full(4, -span), np.full(4, span))
    return np.where(torque == 0.0, 0.0, out)


class SuvVehicle(veh.StepDriver):
    """The SUV plant: `sim.vehicle.StepDriver` on the step of this module's layouts."""

    def __init__(self, params: PlantParams, road: EffectiveRoad, state: FloatArray,
                 cache_dir: Path | None = None) -> None:
        self.layout = lay = layout_of(params)
        super().__init__(params, road, state, build_step, lay.n_motors, cache_dir)
        self._cmd_view = self._cmd.reshape((lay.n_motors, self.n_sub), order="F")

    def step(self, command: FloatArray) -> None:
        """Advance one step; `command` (n_motors) is held over it (each motor's total)."""
        self._cmd_view[:] = np.asarray(command, dtype=np.float64)[:, None]
        self._advance("SUV plant")
