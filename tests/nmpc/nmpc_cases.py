"""Canned NMPC problems for the tests: steady states and bump previews."""

from __future__ import annotations

import numpy as np

from nmpc.bench import sample_preview
from nmpc.model import ModelParams, reference_accel, steady_state
from nmpc.solver import RtiController

SPEED = 30.0 / 3.6
TORQUE = -2.0  # the paper's "marginally negative" request


def balance_torque(v: float, params: ModelParams) -> float:
    """Motor torque whose flat-road acceleration at v is zero (eq 37)."""
    per_nm = reference_accel(1.0, v, params) - reference_accel(0.0, v, params)
    return -reference_accel(0.0, v, params) / per_nm


def bump_preview(ctrl: RtiController, hit_time: float, rear: bool = False,
                 v: float = SPEED, time_shift: float = 0.0) -> np.ndarray:
    """Preview with the front (or rear) axle reaching the bump `hit_time` s from now."""
    p = ctrl.params
    s_front = -v * hit_time + (p.wheelbase if rear else 0.0)
    return sample_preview(ctrl.preview_times() + time_shift, s_front, v, p)


def steady_case(ctrl: RtiController, preview: np.ndarray | None = None,
                torque: float = TORQUE, v: float = SPEED,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(x0, preview, pending, torque_request) at steady state with constant pending."""
    road = np.zeros(ctrl.preview_shape) if preview is None else preview
    return (steady_state(v, torque, ctrl.params), road, np.full(ctrl.n_pending, torque),
            torque)
