"""Estimator on the plant with sensor noise: speed and acceleration from the FL wheel."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gateway.common.codec import Codec, Decoded
from gateway.config import load_config
from gateway.estimator import Estimator, Measurements
from gateway.tools.lockstep import run_lockstep
from sim.params import load_params
from sim.scenario import load_scenario


@pytest.mark.slow
def test_speed_and_accel_follow_the_plant() -> None:
    cfg = load_config()
    cfg = replace(cfg, controller=replace(cfg.controller, kind="passive"))
    run = run_lockstep(cfg, load_scenario("zebra-bump"), load_params(), seed=1)
    codec = Codec()
    est = Estimator(cfg.estimator, cfg.controller.model.radius_front, 0.01)
    t, v, a = [], [], []
    for msg in run.frames:
        if msg.arbitration_id != 0x200:
            continue
        dec = codec.decode(msg)
        assert isinstance(dec, Decoded)
        w = dec.values
        e = est.update(Measurements((w["WheelSpeedFL"], w["WheelSpeedFR"], w["WheelSpeedRL"],
                                     w["WheelSpeedRR"]), (0.0, 0.0, 0.0, 0.0), 0.0))
        t.append(msg.timestamp)
        v.append(e.speed)
        a.append(e.accel)
    truth = run.truth
    v_true = np.interp(t, truth.time, truth.speed)
    a_true = np.interp(t, truth.time, truth.accel)
    sel = np.asarray(t) > 0.5
    speed_err = np.sqrt(np.mean((np.asarray(v)[sel] - v_true[sel]) ** 2))
    assert speed_err < 0.05  # m/s, through encoder quantisation and noise
    # acceleration: the filtered estimate follows the slow content (full-torque launch,
    # release) but not the 10-15 Hz hub ringing, so compare on a 1 s moving average
    k = np.ones(100) / 100
    a_lp, a_true_lp = (np.convolve(x, k, mode="valid") for x in (np.asarray(a)[sel],
                                                                  a_true[sel]))
    assert np.sqrt(np.mean((a_lp - a_true_lp) ** 2)) < 0.15
    assert float(np.max(a_true_lp)) > 2.0  # the launch is in there: the test is not vacuous
