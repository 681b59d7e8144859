"""The bridge between the SUV plant presets (`sim`) and the SUV prediction models (`nmpc.suv`).

Offline only: the paper-step study builds each model from the plant preset's numbers (so the
plant/model mismatch is structure only) and feeds the controller the plant's true state.
`nmpc` itself never imports the plant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from nmpc.suv import IX_DX, IX_DX_DOT, IX_V, IX_ZB, IX_ZB_DOT, IX_ZU, IX_ZU_DOT, SuvModel
from sim import suv as plant_suv
from sim import vehicle as veh
from sim.params import PlantParams

FloatArray = NDArray[np.float64]


def model_from_plant(p: PlantParams, axle: int, shape: float | None = None) -> SuvModel:
    """The model of `axle` with the plant preset's numbers (mismatch = structure only)."""
    c, dr = veh.constants(p), plant_suv.drive_constants(p)
    d, s, t, r = p.drivetrain, p.suspension, p.tyre, p.resistance
    layout = plant_suv.layout_of(p).name
    k = 2 * axle
    ax = s.front if axle == 0 else s.rear
    dmp = ax.damper
    c_z = dmp.b1 * dmp.c1 / (1 + dmp.d1**2) + dmp.b2 * dmp.c2 / (1 + dmp.d2**2)
    return SuvModel(
        layout=layout, axle=axle, corners=2 if layout == "2-on-board" else 1,
        m_b=p.sprung_kg, m_tot=p.mass.total_kg, m_u=float(c.m_u[k]), j_u=float(c.j_w[k]),
        radius=float(c.radius[k]), a=p.geometry.cg_to_front_m, b=p.geometry.cg_to_rear_m,
        h_g=p.mass.cg_height_m, k_z=float(c.k_z[k]), c_z=c_z, k_x=float(c.k_x[k]),
        c_x=float(c.c_x[k]), k_r=float(c.k_r[k]), c_r=t.radial_damping_ns_m,
        k_t=t.tangential_stiffness_n_m, c_t=t.tangential_damping_ns_m,
        gain=1.0 if layout == "in-wheel" else d.gear_ratio * d.efficiency,
        j_drive=dr.j_out if layout == "4-on-board" else dr.j_eq1,
        k_hs=d.halfshaft_stiffness_nm_rad, c_hs=d.halfshaft_damping_nms_rad,
        alpha=p.backlash_half_rad, shape=shape or d.backlash_shape_per_rad,
        tau=p.inverter.lag_s, torque_min=d.torque_min_nm, torque_max=d.torque_max_nm,
        cda_rho=0.5 * r.air_density_kg_m3 * r.cda_m2, f0=r.rolling_f0,
        f2=r.rolling_f2_s2_m2, g=r.gravity_m_s2, m_equiv=plant_suv.equivalent_mass(p),
        pure_delay=p.inverter.delay_s)


def state_from_plant(model: SuvModel, xp: FloatArray, plant: PlantParams) -> FloatArray:
    """This model's state from the plant's true state (state feedback, no estimator)."""
    c = veh.constants(plant)
    k = 2 * model.axle
    out = np.zeros(model.n_states)
    lx = float(c.lx[k])
    out[IX_V] = xp[veh.VXB]
    out[IX_ZB] = xp[veh.ZB] + lx * xp[veh.PITCH]
    out[IX_ZB_DOT] = xp[veh.VZB] + lx * xp[veh.WPITCH]
    out[IX_DX] = xp[veh.XR + k]
    out[IX_DX_DOT] = xp[veh.VXU + k] - xp[veh.VXB]
    out[IX_ZU], out[IX_ZU_DOT] = xp[veh.ZU + k], xp[veh.VZU + k]
    lay = plant_suv.layout_of(plant)
    base = plant_suv.BASE
    om_s = twist = 0.0
    if lay.name == "4-on-board":
        om_s, twist = xp[base + k], xp[base + 4 + k]
    elif lay.name == "2-on-board":
        om_s, twist = xp[base + 5 * model.axle], xp[base + 5 * model.axle + 2]
    if model.on_board:  # keep the twist rate of the plant (the model has no slip)
        wheel = xp[veh.OMEGA + k] if model.corners == 1 else 0.5 * (
            xp[veh.OMEGA + k] + xp[veh.OMEGA + k + 1])
        out[7] = out[IX_V] + out[IX_DX_DOT]
        out[7] = out[7] / model.radius + (om_s - wheel)
        out[8] = twist
    out[model.ix_tm] = xp[lay.tm[lay.motor_of_corner[k]]]
    return out
