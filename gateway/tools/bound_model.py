"""Single shooting on the plant's own step: a correction sequence's objective and its gradient.

The rollout chains the plant's compiled step (`sim.vehicle.build_step`, 1 ms RK4 substeps
of the 39-state model, eqs 5-27) over the optimised interval, with the road under each
wheel looked up inside the graph from the plant's own enveloped road (`EffectiveRoad`,
eqs 1-4), so that the gradient also sees a wheel reaching the bump earlier or later. The
motor command of each 10 ms step is the driver's request plus the correction the gateway
sent one inverter delay earlier (the delay is a shift of the sequence; the lag, eq 27, is a
state of the model). Outputs: the sum of the squared body acceleration error (the IMU's
specific force, as the plant's sensor computes it, against the eq-37 reference at the
front-left wheel speed) over the KPI window's steps, the front-left wheel speed averaged
around the window's entry, and their exact reverse-mode gradients, compiled to C once per
backlash smoothing (the continuation parameter, eq 22's a_d) and cached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from gateway.common.casadi_build import compiled
from gateway.tools import kpi
from sim import vehicle as veh
from sim.params import PlantParams
from sim.road import CORNER_TRACK, EffectiveRoad

FloatArray = NDArray[np.float64]
ROAD_MARGIN_M = 3.0  # road looked up this far around the stations the rollout can reach


@dataclass(frozen=True)
class Problem:
    """One rollout: the start state and the per-step data, from a reference run.

    Step i starts `delay_steps` after knot i is sent; `request[i]` is the driver's request
    in the command of step i, `drive_ref[i]` the traction part of the eq-37 reference at
    the step's end sample, `weight[i]` 1 where that sample lies in the KPI window and
    `entry[i]` the averaging weights of the entry speed (sum 1).
    """

    x0: FloatArray
    request: FloatArray
    drive_ref: FloatArray
    weight: FloatArray
    entry: FloatArray
    station_lo: float
    station_hi: float

    @property
    def n(self) -> int:
        """Knots (= rollout steps)."""
        return int(self.request.size)


def with_smoothing(params: PlantParams, a_d: float) -> PlantParams:
    """The plant with eq 22's backlash smoothing `a_d` (1/rad): the continuation parameter."""
    return replace(params, drivetrain=replace(params.drivetrain, backlash_shape_per_rad=a_d))


def _road_lookup(road: EffectiveRoad, lo: float, hi: float) -> list[ca.Function]:
    """Per track: station -> (w, tan beta), linear on the plant's grid (eqs 1-4)."""
    i0 = max(0, math.floor((lo - road.x0) / road.dx))
    i1 = min(road.station.size, math.ceil((hi - road.x0) / road.dx) + 2)
    grid = road.station[i0:i1]
    out = []
    for track in (0, 1):
        vals = np.vstack((road.w[track, i0:i1], road.tan_beta[track, i0:i1]))
        out.append(ca.interpolant(f"quadgw_bound_road{track}", "linear", [grid],
                                  vals.ravel(order="F")))
    return out


def _step_with_road(params: PlantParams, road: EffectiveRoad, lo: float,
                    hi: float) -> ca.Function:
    """(x, command) -> (x after one 10 ms step, [IMU specific force, omega_FL]) (eqs 5-27)."""
    step = veh.build_step(params)
    n = params.integration.substeps
    dt = params.integration.step_s
    consts = veh.constants(params)
    tau = np.arange(2 * n + 1) * (0.5 * dt / n)
    look = [f.map(2 * n + 1) for f in _road_lookup(road, lo, hi)]
    x = ca.MX.sym("x", veh.N_STATES)
    cmd = ca.MX.sym("cmd")
    rows_w, rows_tb = [], []
    for k in range(4):
        start = x[veh.XB] + float(consts.lx[k]) + x[veh.XR + k]
        path = start + x[veh.VXU + k] * ca.DM(tau).T
        wt = look[CORNER_TRACK[k]](path)
        rows_w.append(wt[0, :])
        rows_tb.append(wt[1, :])
    road_m = ca.vertcat(*rows_w, *rows_tb)
    traj, acc = step(x, ca.repmat(cmd, 1, n), road_m)
    x1 = traj[:, n - 1]
    g = params.resistance.gravity_m_s2
    pitch = x1[veh.PITCH]
    if params.sensors.imu.pitch_gravity:  # as sim.sensors.imu_accel, without the noise
        fx = acc[0] * ca.cos(pitch) + (acc[1] + g) * ca.sin(pitch)
    else:
        fx = acc[0]
    return ca.Function("quadgw_bound_step", [x, cmd], [x1, ca.vertcat(fx, x1[veh.OMEGA])])


class Shooting:
    """The compiled objective and gradient of one problem at one backlash smoothing.

    Objective: the sum of squared acceleration errors over the window plus
    `speed_weight (|v_entry - v_ref| - speed_tol)^2` beyond the tolerance (one scalar, so
    one reverse sweep gives its gradient).
    """

    def __init__(self, params: PlantParams, road: EffectiveRoad, prob: Problem,
                 vp: kpi.VehicleConstants, a_d: float, speed_tol: float,
                 speed_weight: float) -> None:
        p = with_smoothing(params, a_d)
        n = prob.n
        step = _step_with_road(p, road, prob.station_lo, prob.station_hi)
        roll = step.mapaccum("quadgw_bound_roll", n)
        u = ca.MX.sym("u", n)
        x0 = ca.MX.sym("x0", veh.N_STATES)
        req = ca.MX.sym("req", n)
        dref = ca.MX.sym("dref", n)
        wgt = ca.MX.sym("w", n)
        ent = ca.MX.sym("entry", n)
        v_ref = ca.MX.sym("v_ref")
        _, y = roll(x0, (req + u).T)
        v = y[1, :].T * vp.r_front
        res = 0.5 * vp.rho * vp.cda * v * v + (vp.f0 + vp.f2 * v * v) * vp.m_tot * vp.g
        err = y[0, :].T - (dref - res / vp.m_equiv)  # eq 37 at the wheel speed
        j_err = ca.sum1(wgt * err * err)
        v_entry = ca.dot(ent, v)
        over = ca.fmax(ca.fabs(v_entry - v_ref) - speed_tol, 0.0)
        total = j_err + speed_weight * over * over
        outs = [total, ca.gradient(total, u), j_err, v_entry, err]
        fn = ca.Function(f"quadgw_bound_shoot_{n}", [u, x0, req, dref, wgt, ent, v_ref], outs)
        self.fn = compiled(fn)
        self.args = [prob.x0, prob.request, prob.drive_ref, prob.weight, prob.entry]
        self.n, self.a_d = n, a_d
        self.v_ref = float(self.fn(np.zeros(n), *self.args, 0.0)[3])

    def __call__(self, u: FloatArray) -> tuple[float, FloatArray]:
        """The objective of the sequence `u` (entry speed held to u = 0's) and its gradient."""
        out = self.fn(u, *self.args, self.v_ref)
        return float(out[0]), np.asarray(out[1]).ravel()

    def evaluate(self, u: FloatArray) -> tuple[float, float, FloatArray]:
        """(sum of squared errors, entry speed, error of every step) of `u`."""
        out = self.fn(u, *self.args, self.v_ref)
        return float(out[2]), float(out[3]), np.asarray(out[4]).ravel()
