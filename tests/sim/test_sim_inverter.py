"""The inverter accepts only checked, fresh, active corrections; delay and limits."""

from __future__ import annotations

import can
import numpy as np
import pytest

from gateway.common.codec import Codec
from sim.inverter import CORRECTION_MSG, Inverter
from sim.params import PlantParams

STEP = 0.01


@pytest.fixture()
def codec() -> Codec:
    return Codec()


@pytest.fixture()
def gw() -> Codec:
    """The gateway's own codec (its transmit counters)."""
    return Codec()


def correction(gw: Codec, value: float, active: bool = True, t: float = 0.0) -> can.Message:
    return gw.encode(CORRECTION_MSG, {"TorqueCorrection": value,
                                      "CorrectionActive": float(active)}, timestamp=t)


def test_valid_correction_is_added(params: PlantParams, codec: Codec, gw: Codec) -> None:
    inv = Inverter(params, codec)
    inv.on_frame(correction(gw, 5.0), 0.0)
    assert inv.update(10.0, 0.0) == pytest.approx(15.0)
    assert inv.applied
    inv.on_frame(correction(gw, -3.0), 0.01)
    assert inv.update(10.0, 0.01) == pytest.approx(7.0)


def test_bad_crc_is_ignored_and_drops_the_correction(params: PlantParams, codec: Codec,
                                                     gw: Codec) -> None:
    inv = Inverter(params, codec)
    inv.on_frame(correction(gw, 5.0), 0.0)
    assert inv.update(10.0, 0.0) == pytest.approx(15.0)
    bad = correction(gw, 8.0, t=0.01)
    bad.data[0] ^= 0xFF
    inv.on_frame(bad, 0.01)
    assert inv.update(10.0, 0.01) == pytest.approx(10.0)
    assert not inv.applied and inv.rejected == 1
    assert inv.rx.stats.bad_total == 1


def test_stale_correction_is_ignored(params: PlantParams, codec: Codec, gw: Codec) -> None:
    inv = Inverter(params, codec)
    timeout = codec.table.by_name[CORRECTION_MSG].timeout_s
    inv.on_frame(correction(gw, 5.0), 0.0)
    assert inv.update(0.0, timeout) == pytest.approx(5.0)      # still fresh at the limit
    assert inv.update(0.0, timeout + STEP) == pytest.approx(0.0)  # one step later: stale
    assert not inv.applied


def test_inactive_correction_is_ignored(params: PlantParams, codec: Codec, gw: Codec) -> None:
    inv = Inverter(params, codec)
    inv.on_frame(correction(gw, 5.0, active=False), 0.0)
    assert inv.update(10.0, 0.0) == pytest.approx(10.0)
    assert not inv.applied


def test_repeated_counter_is_rejected(params: PlantParams, codec: Codec, gw: Codec) -> None:
    inv = Inverter(params, codec)
    first = correction(gw, 5.0)
    inv.on_frame(first, 0.0)
    assert inv.update(0.0, 0.0) == pytest.approx(5.0)
    inv.on_frame(first, 0.01)  # a replayed frame: same counter
    assert inv.update(0.0, 0.01) == pytest.approx(0.0)


def test_other_frames_do_not_touch_the_correction(params: PlantParams, codec: Codec,
                                                  gw: Codec) -> None:
    inv = Inverter(params, codec)
    inv.on_frame(correction(gw, 5.0), 0.0)
    status = gw.encode("GW_Status", {"GatewayState": 2, "FaultBits": 0, "SolverTime": 0.3,
                                     "SolverIterations": 1})
    inv.on_frame(status, 0.005)
    assert inv.update(0.0, 0.01) == pytest.approx(5.0)


def test_total_is_limited_to_the_motor_range(params: PlantParams, codec: Codec,
                                             gw: Codec) -> None:
    inv = Inverter(params, codec)
    inv.on_frame(correction(gw, 20.0), 0.0)
    assert inv.update(50.0, 0.0) == pytest.approx(params.drivetrain.torque_max_nm)
    inv.on_frame(correction(gw, -20.0), 0.01)
    assert inv.update(-25.0, 0.01) == pytest.approx(params.drivetrain.torque_min_nm)


def test_delay_line(params: PlantParams, codec: Codec) -> None:
    inv = Inverter(params, codec, initial_command=1.0)
    offsets = tuple((np.arange(10, dtype=np.float64) * 0.001).tolist())
    delay_steps = round(params.inverter.delay_s / STEP)
    for k in range(30):
        inv.update(2.0 + k, k * STEP)
        out = inv.delayed(offsets)
        expected = 1.0 if k < delay_steps else 2.0 + k - delay_steps
        assert np.all(out == expected), (k, out)
