"""PlantNode on a python-can virtual bus: schedule, frames, determinism, robustness."""

from __future__ import annotations

import itertools
from collections import Counter
from typing import Any

import can
import numpy as np
import pytest

from gateway.common.codec import Codec, Decoded, RxChecker
from gateway.common.route import RouteMap
from sim import vehicle as veh
from sim.node import PLANT_NODES, PlantNode
from sim.params import PlantParams
from sim.scenario import load_scenario

_IDS = itertools.count()


def record(params: PlantParams, name: str, seed: int, duration: float,
           warm_up: bool = False) -> list[can.Message]:
    channel = f"sim-node-{next(_IDS)}"
    opts: dict[str, Any] = {"interface": "virtual", "channel": channel,
                            "preserve_timestamps": True}
    plant_bus, mon = can.Bus(**opts), can.Bus(**opts)
    try:
        node = PlantNode(params, load_scenario(name), plant_bus, seed=seed)
        if warm_up:
            node.warm_up(seed=seed)
            assert mon.recv(0.05) is None  # the warm-up sends nothing
        frames = []
        for k in range(1, round(duration / 0.01) + 1):
            node.step_to(k * 0.01)
            while (m := mon.recv(0)) is not None:
                frames.append(m)
        return frames
    finally:
        plant_bus.shutdown()
        mon.shutdown()


def key(frames: list[can.Message]) -> list[tuple[int, bytes, float]]:
    return [(m.arbitration_id, bytes(m.data), m.timestamp) for m in frames]


def test_same_seed_gives_identical_frames(params: PlantParams) -> None:
    a = record(params, "iso8608-b", 5, 1.0)
    b = record(params, "iso8608-b", 5, 1.0)
    assert len(a) > 500
    assert key(a) == key(b)
    c = record(params, "iso8608-b", 6, 1.0)
    assert [k[:1] + k[2:] for k in key(c)] == [k[:1] + k[2:] for k in key(a)]  # same schedule
    assert key(c) != key(a)  # different sensor noise


def test_warm_up_leaves_the_run_unchanged(params: PlantParams) -> None:
    assert key(record(params, "zebra-bump", 3, 0.5, warm_up=True)) == key(
        record(params, "zebra-bump", 3, 0.5))


def test_schedule_follows_the_dbc_table(params: PlantParams) -> None:
    codec = Codec()
    frames = record(params, "zebra-bump", 0, 1.0)
    counts = Counter(m.arbitration_id for m in frames)
    expected = {s.frame_id: round(1.0 / s.period_s) + 1 for node in PLANT_NODES
                for s in codec.table.sent_by(node)}
    assert dict(counts) == expected  # t = 0 and every period up to 1.0 s inclusive
    stamps = sorted({m.timestamp for m in frames})
    assert stamps[0] == 0.0 and stamps[-1] == pytest.approx(1.0)
    assert np.allclose(np.diff(stamps), 0.01)


def test_every_frame_passes_the_receive_checks(params: PlantParams) -> None:
    rx = RxChecker(Codec())
    frames = record(params, "zebra-bump", 1, 2.0)
    results = [rx.check(m, m.timestamp) for m in frames]
    assert all(isinstance(r, Decoded) for r in results), [r for r in results
                                                          if not isinstance(r, Decoded)][:3]


def test_sensor_frames_agree_with_the_truth(params: PlantParams) -> None:
    channel = f"sim-node-{next(_IDS)}"
    opts: dict[str, Any] = {"interface": "virtual", "channel": channel,
                            "preserve_timestamps": True}
    plant_bus, mon = can.Bus(**opts), can.Bus(**opts)
    codec = Codec()
    sc = load_scenario("step")
    route: RouteMap = sc.route
    latency = params.sensors.gps.latency_s
    try:
        node = PlantNode(params, sc, plant_bus, seed=2)
        node.step_to(1.5)
        tr = node.truth
        lat = None
        while (m := mon.recv(0)) is not None:
            d = codec.decode(m)
            assert isinstance(d, Decoded)
            i = round(m.timestamp / 0.01) - 1
            if i < 10:
                continue
            if d.name == "WheelSpeeds":
                meas = np.array([d.values[f"WheelSpeed{c}"] for c in veh.CORNERS])
                assert np.allclose(meas, tr.wheel_speed[i], rtol=0.01, atol=0.02)
            elif d.name == "SuspensionTravel":
                meas = np.array([d.values[f"SuspTravel{c}"] for c in veh.CORNERS])
                assert np.allclose(meas, tr.susp_travel[i] * 1000.0, atol=1.0)
            elif d.name == "IMU_Accel":
                assert d.values["AccelLongitudinal"] == pytest.approx(tr.accel[i], abs=0.1)
                assert d.values["AccelVertical"] == pytest.approx(9.81, abs=0.1)
            elif d.name == "VBOX_RTK_LAT":
                lat = d.values["LatitudeRTK"]
            elif d.name == "VBOX_RTK_LON" and lat is not None:
                east, north = route.from_latlon_min(lat, d.values["LongitudeRTK"])
                station, lateral = route.project(float(east), float(north))
                truth = float(np.interp(m.timestamp - latency, tr.time, tr.station))
                assert station == pytest.approx(truth, abs=0.05)
                assert abs(lateral) < 0.05
            elif d.name == "VBOX_2":
                assert d.values["Heading"] == pytest.approx(sc.spec.route.heading_deg, abs=0.5)
                assert d.values["Speed"] * 1852 / 3600 == pytest.approx(tr.speed[i], abs=0.1)
            elif d.name == "INV_Feedback":
                assert d.values["TorqueActual"] == pytest.approx(tr.torque_applied[i], abs=0.01)
                assert d.values["InverterState"] == 2
    finally:
        plant_bus.shutdown()
        mon.shutdown()


def test_a_valid_correction_from_the_bus_reaches_the_wheels(params: PlantParams) -> None:
    channel = f"sim-node-{next(_IDS)}"
    opts: dict[str, Any] = {"interface": "virtual", "channel": channel,
                            "preserve_timestamps": True}
    plant_bus, gw_bus = can.Bus(**opts), can.Bus(**opts)
    gw = Codec()
    try:
        node = PlantNode(params, load_scenario("step"), plant_bus)
        for k in range(1, 80):
            t = k * 0.01
            node.step_to(t)
            if t >= 0.2:
                gw_bus.send(gw.encode("GW_TorqueCorrection",
                                      {"TorqueCorrection": 10.0, "CorrectionActive": 1},
                                      timestamp=t))
        tr = node.truth
        delay = params.inverter.delay_s
        assert np.all(tr.correction_applied[tr.time > 0.215] == 1.0)
        assert np.all(tr.torque_command[tr.time > 0.215] == pytest.approx(10.0))
        assert np.all(tr.torque_applied[tr.time <= 0.2 + delay + 1e-9] == 0.0)
        assert tr.torque_applied[tr.time > 0.2 + delay + 1e-9][0] > 0.0
        assert tr.torque_applied[-1] > 5.0
    finally:
        plant_bus.shutdown()
        gw_bus.shutdown()


class FlakyBus(can.BusABC):
    """A bus whose send fails with ENOBUFS every other frame and whose receive sometimes
    fails with ENETDOWN."""

    def __init__(self) -> None:
        super().__init__(channel="flaky")
        self.calls = 0
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.calls += 1
        if self.calls % 2:
            raise can.CanOperationError("No buffer space available", error_code=105)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        if self.calls % 3 == 0:
            raise can.CanOperationError("Network is down", error_code=100)
        return None, False


class RecordingBus(can.BusABC):
    """A bus that keeps what is sent and never receives."""

    def __init__(self) -> None:
        super().__init__(channel="recording")
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_send_errors_are_counted_and_survived(params: PlantParams) -> None:
    bus = FlakyBus()
    node = PlantNode(params, load_scenario("step"), bus)
    node.step_to(0.5)
    assert node.send_errors > 0 and node.recv_errors > 0
    assert node.frames_sent == len(bus.sent) == bus.calls - node.send_errors
    assert node.truth.time[-1] == pytest.approx(0.5)


def test_truth_record(params: PlantParams) -> None:
    bus = FlakyBus()
    node = PlantNode(params, load_scenario("zebra-bump"), bus)
    node.step_to(1.0)
    node.step_to(1.0)  # no-op
    tr = node.truth
    assert tr.time.shape == (100,) and tr.susp_travel.shape == (100, 4)
    assert tr.wheel_speed.shape == (100, 4)
    assert np.all(np.diff(tr.station) >= 0.0)
    assert tr.torque_request[0] == pytest.approx(57.0)
    assert tr.comfort_enable[0] == 1.0


def test_a_reading_beyond_its_dbc_range_is_sent_as_the_range_end(params: PlantParams) -> None:
    """A sensor saturates: a wheel speed or travel beyond what the frame can carry goes on
    the bus as the DBC's limit (the receive checks then see a valid, saturated frame)."""
    bus = RecordingBus()
    node = PlantNode(params, load_scenario("step"), bus)
    node.step_to(0.1)
    node._builders["WheelSpeeds"] = lambda: {"WheelSpeedFL": 1e6, "WheelSpeedFR": -1e6,
                                             "WheelSpeedRL": 20.0, "WheelSpeedRR": 20.0}
    node._builders["SuspensionTravel"] = lambda: {"SuspTravelFL": -1e4, "SuspTravelFR": 0.0,
                                                  "SuspTravelRL": 1e4, "SuspTravelRR": 1.5}
    bus.sent.clear()
    node.step_to(0.11)
    codec = Codec()
    got = {d.name: d.values for m in bus.sent
           if isinstance(d := codec.decode(m), Decoded)}
    ws, travel = got["WheelSpeeds"], got["SuspensionTravel"]
    wdef = codec.db.get_message_by_name("WheelSpeeds")
    tdef = codec.db.get_message_by_name("SuspensionTravel")
    assert ws["WheelSpeedFL"] == wdef.get_signal_by_name("WheelSpeedFL").maximum
    assert ws["WheelSpeedFR"] == wdef.get_signal_by_name("WheelSpeedFR").minimum
    assert ws["WheelSpeedRL"] == pytest.approx(20.0)
    assert travel["SuspTravelFL"] == tdef.get_signal_by_name("SuspTravelFL").minimum
    assert travel["SuspTravelRL"] == tdef.get_signal_by_name("SuspTravelRL").maximum
    assert travel["SuspTravelRR"] == pytest.approx(1.5, abs=0.05)
