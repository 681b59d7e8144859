"""Build the gateway's parts from the validated configuration (once, at start-up)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gateway.common.codec import Codec
from gateway.common.envelope import envelope
from gateway.common.route import RouteMap, straight_route
from gateway.config import GatewayConfig
from gateway.controller import NmpcController, ZeroController
from gateway.core import AdaptiveController, Controller, GatewayCore
from gateway.estimator import Estimator
from gateway.localisation import Localiser
from gateway.mass import MassEstimator
from gateway.powertrain import PowertrainTracker
from gateway.preview import PreviewSampler
from gateway.store import LatestValueStore


def make_controller(cfg: GatewayConfig, period: float) -> Controller:
    """The configured controller; the NMPC's limits never exceed the safety layer's."""
    c = cfg.controller
    if c.kind == "passive":
        return ZeroController(np.zeros(1))
    settings = replace(c.nmpc, loop_dt=period,
                       corr_max=min(c.nmpc.corr_max, cfg.safety.corr_max_nm))
    ident = cfg.identification
    if ident.enabled and ident.adapt:  # the compiled function takes delays up to the bound
        settings = replace(settings, max_delay_s=max(ident.delay_max_s, settings.delay(c.model)))
    model = replace(c.model, torque_min=max(c.model.torque_min, cfg.safety.torque_min_nm),
                    torque_max=min(c.model.torque_max, cfg.safety.torque_max_nm))
    return NmpcController(settings, model, c.speed_ref_tau_s, c.twist_gain_rate, c.twist_gain,
                          c.flank_hold)


def build_core(cfg: GatewayConfig, codec: Codec, store: LatestValueStore,
               route: RouteMap | None, controller: Controller | None = None) -> GatewayCore:
    """Assemble estimator, localiser, preview sampler, controller and safety into a core.

    `route` None (the passive controller only): localisation is never valid, so the
    preview, sampled from a flat placeholder route, is never used."""
    table = codec.table
    period = table.by_name["GW_TorqueCorrection"].period_s
    ctrl = controller if controller is not None else make_controller(cfg, period)
    model = cfg.controller.model
    tracker = make_tracker(cfg, period, ctrl)
    a, b = model.cg_to_front, model.wheelbase - model.cg_to_front
    horizon = float(ctrl.node_times[-1]) if ctrl.node_times.size else 0.0
    if tracker is not None and isinstance(ctrl, AdaptiveController):
        horizon += max(cfg.identification.delay_max_s - tracker.delay_s, 0.0)
    lookahead = a + cfg.safety.speed_max_kmh / 3.6 * horizon
    env = cfg.controller.envelope
    flat = route if route is not None else straight_route(10.0, 1.0, 0.0, 0.0, 0.0)
    sampler = PreviewSampler(flat, lambda s, z: envelope(s, z, env), a, b, ctrl.node_times)
    gps_timeout = max(table.by_name[n].timeout_s for n in ("VBOX_RTK_LAT", "VBOX_RTK_LON"))
    localiser = Localiser(route, cfg.route, lookahead_m=lookahead, lookbehind_m=b,
                          gps_timeout_s=gps_timeout)
    estimator = Estimator(cfg.estimator, model.radius_front, period)
    mass = (MassEstimator(cfg.mass_estimation, model, period)
            if cfg.mass_estimation.enabled else None)
    return GatewayCore(cfg, codec, store, ctrl, estimator, localiser, sampler,
                       model.radius_front, tracker, mass)


def make_tracker(cfg: GatewayConfig, period: float, ctrl: Controller
                 ) -> PowertrainTracker | None:
    """The online identification when configured; the controller starts from the figures
    of its state file, if any."""
    ident = cfg.identification
    if not ident.enabled:
        return None
    nmpc, model = cfg.controller.nmpc, cfg.controller.model
    if not isinstance(ctrl, AdaptiveController):  # e.g. passive: estimate, never retime
        ident = replace(ident, adapt=False)
    tracker = PowertrainTracker(ident, period, nmpc.delay(model), model.motor_lag,
                                (cfg.safety.torque_min_nm, cfg.safety.torque_max_nm))
    if ident.adapt and isinstance(ctrl, AdaptiveController):
        try:
            ctrl.set_powertrain(tracker.delay_s, tracker.lag_s)
        except ValueError:  # a controller built for less: it keeps its own figures
            tracker.delay_s, tracker.lag_s = nmpc.delay(model), model.motor_lag
    return tracker
