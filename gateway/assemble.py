"""Build the gateway's parts from the validated configuration (once, at start-up)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gateway.common.codec import Codec
from gateway.common.envelope import envelope
from gateway.common.route import RouteMap, straight_route
from gateway.config import GatewayConfig
from gateway.controller import NmpcController, ZeroController
from gateway.core import Controller, GatewayCore
from gateway.estimator import Estimator
from gateway.localisation import Localiser
from gateway.preview import PreviewSampler
from gateway.store import LatestValueStore


def make_controller(cfg: GatewayConfig, period: float) -> Controller:
    """The configured controller; the NMPC's limits never exceed the safety layer's."""
    c = cfg.controller
    if c.kind == "passive":
        return ZeroController(np.zeros(1))
    settings = replace(c.nmpc, loop_dt=period,
                       corr_max=min(c.nmpc.corr_max, cfg.safety.corr_max_nm))
    model = replace(c.model, torque_min=max(c.model.torque_min, cfg.safety.torque_min_nm),
                    torque_max=min(c.model.torque_max, cfg.safety.torque_max_nm))
    return NmpcController(settings, model, c.speed_ref_tau_s)


def build_core(cfg: GatewayConfig, codec: Codec, store: LatestValueStore,
               route: RouteMap | None, controller: Controller | None = None) -> GatewayCore:
    """Assemble estimator, localiser, preview sampler, controller and safety into a core.

    `route` None (the passive controller only): localisation is never valid, so the
    preview, sampled from a flat placeholder route, is never used."""
    table = codec.table
    period = table.by_name["GW_TorqueCorrection"].period_s
    ctrl = controller if controller is not None else make_controller(cfg, period)
    model = cfg.controller.model
    a, b = model.cg_to_front, model.wheelbase - model.cg_to_front
    horizon = float(ctrl.node_times[-1]) if ctrl.node_times.size else 0.0
    lookahead = a + cfg.safety.speed_max_kmh / 3.6 * horizon
    env = cfg.controller.envelope
    flat = route if route is not None else straight_route(10.0, 1.0, 0.0, 0.0, 0.0)
    sampler = PreviewSampler(flat, lambda s, z: envelope(s, z, env), a, b, ctrl.node_times)
    gps_timeout = max(table.by_name[n].timeout_s for n in ("VBOX_RTK_LAT", "VBOX_RTK_LON"))
    localiser = Localiser(route, cfg.route, lookahead_m=lookahead, lookbehind_m=b,
                          gps_timeout_s=gps_timeout)
    estimator = Estimator(cfg.estimator, model.radius_front, period)
    return GatewayCore(cfg, codec, store, ctrl, estimator, localiser, sampler,
                       model.radius_front)
