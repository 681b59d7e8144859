"""Prediction models of the paper's SUV (Stano et al. 2024, Sections 3.2-3.5) for the RTI NMPC.

One model per corner for 'In-wheel' and '4 on-board' (eqs 28-33, state eqs 39-40), one
per axle for '2 on-board' (eqs 5-27, state eq 41), as in the paper's distributed control
(Fig. 1). Each model has the corner (or the axle's two corners, taken equal: the study's
road is symmetric) in detail and the rest of the vehicle as the apparent mass of eqs 16 /
30, driven by the other corners' requested torques (eqs 12 / 29, parameters of eqs 42-43).

States (SI): v, z_b, z_b', dx = x_u - x_b, dx', z_u, z_u', [omega_s, twist], T_m, where
z_b is the body height at the axle and, on board, omega_s the gear output (or differential
case) speed and twist = theta_s - theta_u. Deliberate simplifications, against eqs 5-33:
no tyre slip (the wheel spin inertia J_u,y rides on the hub, eq 18 folded into eq 17:
the slip dynamics would be stiff at the 1-3 ms steps of the real-time settings); linear
suspension (eq 7 linearised at zero speed) and tyre; positions x_b, x_u, theta_u left out
(only their differences act); eq 8's load transfer with no anti-properties (eq 9 = 0).
Half-shaft: eqs 19-22 with their own shape factor a_d (the paper's accuracy/stiffness
trade-off). Motor: eq 27. Output eq 35, reference eq 37 for the whole vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from nmpc.ocp import NmpcSettings
from nmpc.solver import RtiController

FloatArray = NDArray[np.float64]
IX_V, IX_ZB, IX_ZB_DOT, IX_DX, IX_DX_DOT, IX_ZU, IX_ZU_DOT = range(7)


@dataclass(frozen=True)
class SuvModel:
    """One corner (`corners` 1) or one axle (`corners` 2) of the SUV; `axle` 0 front, 1 rear."""

    layout: str
    axle: int
    corners: int
    m_b: float  # sprung mass
    m_tot: float
    m_u: float  # per corner
    j_u: float  # wheel spin inertia per corner (with the in-wheel rotor)
    radius: float
    a: float
    b: float
    h_g: float
    k_z: float
    c_z: float
    k_x: float
    c_x: float
    k_r: float
    c_r: float
    k_t: float
    c_t: float
    gain: float  # i_t eta_t (1 in the wheel)
    j_drive: float  # gear output (4 on-board) or differential case (2 on-board) inertia
    k_hs: float
    c_hs: float
    alpha: float
    shape: float
    tau: float
    torque_min: float
    torque_max: float
    cda_rho: float  # 1/2 rho C_d A
    f0: float
    f2: float
    g: float
    m_equiv: float  # eq 37 denominator
    pure_delay: float = 0.0

    @property
    def on_board(self) -> bool:
        return self.layout != "in-wheel"

    @property
    def n_states(self) -> int:
        return 10 if self.on_board else 8

    @property
    def ix_tm(self) -> int:
        return self.n_states - 1

    @property
    def wheel_gain(self) -> float:
        """Wheel torque per N m at each corner (the axle's motor splits over two)."""
        return self.gain / self.corners

    @property
    def fz0(self) -> float:
        """Static load of one corner of this axle."""
        share = self.b if self.axle == 0 else self.a
        return 0.5 * self.m_tot * self.g * share / (self.a + self.b)

    @property
    def j_side(self) -> float:
        """Drivetrain inertia each corner's spin carries (eq 30's other corners, plus rotors)."""
        return self.j_drive / self.corners if self.on_board else 0.0

    def _body_force(self, x: Any, t_req: Any) -> tuple[Any, Any]:
        """Eq 12 / 29 numerator and eq 16 / 30 apparent mass."""
        v, n, others = x[IX_V], self.corners, 4 - self.corners
        f_bush = self.k_x * x[IX_DX] + self.c_x * x[IX_DX_DOT]                     # eq 13
        f_roll = (self.f0 + self.f2 * v * v) * (self.m_tot * self.g - n * self.fz0)  # eq 15
        drive = others * self.wheel_gain * t_req / self.radius
        m_app = self.m_b + others * (self.m_u + (self.j_u + self.j_side) / self.radius**2)
        return n * f_bush + drive - self.cda_rho * v * v - f_roll, m_app        # eq 14

    def accel(self, x: Any, torque_request: Any) -> Any:
        """Eq 35: the sprung mass's longitudinal acceleration (eq 12 / 29)."""
        force, m_app = self._body_force(x, torque_request)
        return force / m_app

    def reference(self, torque_request: Any, v: Any) -> Any:
        """Eq 37 for the whole vehicle (all four corners at the request)."""
        resist = (self.f0 + self.f2 * v * v) * self.m_tot * self.g + self.cda_rho * v * v
        return (4 * self.wheel_gain * torque_request / self.radius - resist) / self.m_equiv

    def halfshaft(self, twist: Any, rate: Any) -> Any:
        """Eqs 19-22 (tanh form, dead band +-alpha, as the plant)."""
        f1 = 0.5 * (1.0 + ca.tanh(self.shape * (twist - self.alpha)))
        f2 = 0.5 * (1.0 + ca.tanh(-self.shape * (twist + self.alpha)))
        return (self.k_hs * (twist - self.alpha) * f1 + self.k_hs * (twist + self.alpha) * f2
                + self.c_hs * rate * (f1 + f2))

    def derivative(self, x: Any, cmd: Any, w: Any, tan_beta: Any, torque_request: Any) -> Any:
        """dx/dt: eqs 5/28 (heave), 10-11, 12/29, 13, 17 + 18, 19-22, 23-25/32, 27 or 33."""
        k = 2 * self.axle
        wk, tb = w[k], tan_beta[k]
        v, zb, zb_d = x[IX_V], x[IX_ZB], x[IX_ZB_DOT]
        dx_d, zu, zu_d, t_m = x[IX_DX_DOT], x[IX_ZU], x[IX_ZU_DOT], x[self.ix_tm]
        vxu = v + dx_d
        accel = self.accel(x, torque_request)
        f_up = self.k_z * (zu - zb) + self.c_z * (zu_d - zb_d)                     # eqs 6-7
        defl, defl_d = wk - zu, tb * vxu - zu_d
        cos_b = 1.0 / ca.sqrt(1.0 + tb * tb)
        f_struct = ((self.fz0 + self.k_r * defl + self.c_r * defl_d) * cos_b
                    - (self.k_t * defl + self.c_t * defl_d) * tb * cos_b)            # eq 11
        f_bush = self.k_x * x[IX_DX] + self.c_x * dx_d
        if self.on_board:
            om_s, twist = x[7], x[8]
            t_wheel = self.halfshaft(twist, om_s - vxu / self.radius)
            dom = (self.gain * t_m - self.corners * t_wheel) / self.j_drive          # eqs 24/32
            extra = [dom, om_s - vxu / self.radius]
        else:
            t_wheel, extra = t_m, []                                                  # eq 33
        f_roll = (self.f0 + self.f2 * v * v) * f_struct
        m_hub = self.m_u + self.j_u / self.radius**2
        hub_acc = (t_wheel / self.radius - f_roll - f_struct * tb - f_bush) / m_hub  # 17 + 18
        m_share = 0.5 * self.m_b * (self.b if self.axle == 0 else self.a) / (self.a + self.b)
        sign = 1.0 if self.axle == 0 else -1.0
        f_transfer = sign * 0.5 * self.m_tot * accel * self.h_g / (self.a + self.b)  # eq 8
        zb_dd = (f_up + f_transfer) / m_share                                         # eq 28
        zu_dd = (f_struct - self.fz0 - f_up) / self.m_u                               # eq 10
        t_m_dot = (cmd - t_m) / self.tau                                              # eq 27
        return ca.vertcat(accel, zb_d, zb_dd, dx_d, hub_acc - accel, zu_d, zu_dd, *extra,
                          t_m_dot)

    def steady(self, v: float, torque: float) -> FloatArray:
        """A rest state at speed `v` (vertical states at zero, torque applied)."""
        x = np.zeros(self.n_states)
        x[IX_V] = v
        if self.on_board:
            x[7] = v / self.radius
        x[self.ix_tm] = torque
        return x


class SuvController(RtiController):
    """The RTI NMPC of `nmpc.solver` on an SUV prediction model (eq 34, box of eq 38)."""

    def __init__(self, settings: NmpcSettings, model: SuvModel) -> None:
        self.model = model
        super().__init__(settings, cast(Any, model))

    def _warm_up_cases(self) -> list[tuple[FloatArray, FloatArray, FloatArray, float]]:
        """One flat-road case at 10 m/s (the quadricycle's cases need its model)."""
        return [(self.model.steady(10.0, 0.0), np.zeros(self.preview_shape),
                 np.zeros(self.n_pending), 0.0)]
