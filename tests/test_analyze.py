"""`quadgw analyze` on synthetic traces built with the codec, and on hand-written candump text."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.common.codec import Codec
from gateway.tools import analyze, kpi
from gateway.trace import TraceRecorder

BUMP_M = 25.0


def synth_trace(path: Path, amp: float, correction: float = 0.0, duration: float = 6.0,
                v0: float = 8.33, torque: float = -2.0, t0: float = 100.0,
                bump: bool = True, imu: bool = True) -> None:
    """A coast-down over a bump: the eq-37 motion plus a decaying 3 Hz oscillation of
    amplitude `amp` [m/s^2] when each axle crosses the bump at BUMP_M."""
    dt, vp = kpi.DT, kpi.DEFAULT_VEHICLE
    n = round(duration / dt) + 1
    t = np.arange(n) * dt
    tq = np.full(n, torque)
    v_ref = kpi.reference_speed(tq, v0, dt, vp)
    x_ref = np.concatenate([[0.0], np.cumsum(0.5 * (v_ref[1:] + v_ref[:-1]) * dt)])
    t_front = float(np.interp(BUMP_M, x_ref, t))
    t_rear = float(np.interp(BUMP_M + vp.wheelbase, x_ref, t))

    def osc(tb: float) -> np.ndarray:
        u = t - tb
        return np.where(u > 0, amp * np.exp(-u / 0.4) * np.sin(2 * np.pi * 3.0 * u), 0.0)

    def travel(tb: float) -> np.ndarray:
        u, on = t - tb, 0.25 / v0
        hit = np.where((u > 0) & (u < on), 20.0 * np.sin(np.pi * u / on), 0.0)
        ring = np.where(u >= on, 5.0 * np.exp(-(u - on) / 0.5)
                        * np.sin(2 * np.pi * 1.5 * (u - on)), 0.0)
        return (hit + ring) if bump else np.zeros(n)

    o = osc(t_front) + osc(t_rear)
    accel = kpi.reference_accel(tq, v_ref, vp) + o
    v = v_ref + np.concatenate([[0.0], np.cumsum(0.5 * (o[1:] + o[:-1]) * dt)])
    front, rear = travel(t_front), travel(t_rear)
    codec = Codec()
    with TraceRecorder(path) as rec:
        for k in range(n):
            ts = t0 + k * dt
            wf, wr = v[k] / vp.r_front, v[k] / vp.r_rear
            rec.record(codec.encode("VCU_TorqueRequest",
                                    {"TorqueRequest": tq[k], "ComfortEnable": 1}, ts))
            rec.record(codec.encode("WheelSpeeds", {"WheelSpeedFL": wf, "WheelSpeedFR": wf,
                                                    "WheelSpeedRL": wr, "WheelSpeedRR": wr}, ts))
            rec.record(codec.encode("SuspensionTravel", {
                "SuspTravelFL": front[k], "SuspTravelFR": front[k],
                "SuspTravelRL": rear[k], "SuspTravelRR": rear[k]}, ts))
            if imu:
                rec.record(codec.encode("IMU_Accel", {"AccelLongitudinal": accel[k],
                                                      "AccelLateral": 0, "AccelVertical": 0}, ts))
            if correction:
                c = correction * np.sin(2 * np.pi * 3.0 * (t[k] - t_front))
                rec.record(codec.encode("GW_TorqueCorrection",
                                        {"TorqueCorrection": c, "CorrectionActive": 1}, ts))
        assert rec.dropped == 0


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("pair")
    passive, controlled = d / "passive.log", d / "controlled.blf"
    synth_trace(passive, 1.0)
    synth_trace(controlled, 0.5, correction=3.0)
    return passive, controlled


def test_halved_oscillation_is_reported_as_50_percent(pair: tuple[Path, Path]) -> None:
    results = [analyze.analyze_trace(p) for p in pair]
    for r in results:
        assert r.event is not None and r.event.detected
        assert r.event.start_m == pytest.approx(BUMP_M, abs=0.15)
        assert r.window[0] == pytest.approx(r.event.start_m - 1.0)
        assert r.window[1] == pytest.approx(r.event.end_m + 1.686 + 3.0)
        assert r.trace.bad_total == 0 and not r.warnings
    red = kpi.reduction_pct(results[0].kpis, results[1].kpis)
    for key in kpi.KPI_KEYS:
        assert red[key] == pytest.approx(50.0, abs=2.0), key
    assert results[0].kpis["rms_acc_error"] > 0.2


def test_cli_json_csv_and_plot(pair: tuple[Path, Path], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    png, csv_file = tmp_path / "fig.png", tmp_path / "sig.csv"
    rc = main(["analyze", str(pair[0]), str(pair[1]), "--json", "--plot", str(png),
               "--csv", str(csv_file)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    assert set(doc) >= {"traces", "window_m", "kpis", "reduction_pct"}
    assert [t["path"] for t in doc["traces"]] == [str(p) for p in pair]
    assert len(doc["kpis"]) == 2 and all(tuple(k) == kpi.KPI_KEYS for k in doc["kpis"])
    assert set(doc["reduction_pct"]) == set(kpi.KPI_KEYS)
    assert len(doc["window_m"]) == 2 and len(doc["window_m"][0]) == 2
    assert doc["traces"][0]["event_detected"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (tmp_path / "sig_passive.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["time [s]", "distance [m]"]
    assert "WheelSpeeds.WheelSpeedFL [rad/s]" in header
    assert "IMU_Accel.AccelLongitudinal [m/s^2]" in header
    assert not any(".CRC" in h or ".AliveCounter" in h for h in header)
    ctrl = (tmp_path / "sig_controlled.csv").read_text().splitlines()[0]
    assert "GW_TorqueCorrection.TorqueCorrection" in ctrl


def test_cli_table(pair: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(pair[0]), str(pair[1])]) == 0
    table = capsys.readouterr().out
    assert "reduction" in table and "rms_acc_error" in table and "%" in table


def test_given_event_replaces_detection(pair: tuple[Path, Path]) -> None:
    r = analyze.analyze_trace(pair[0], kpi.RoadEvent.parse("20:20.25"), 0.5, 2.0)
    assert r.event is not None and not r.event.detected
    assert r.window == pytest.approx((19.5, 20.25 + 1.686 + 2.0))


def test_no_event_uses_whole_trace_with_warning(tmp_path: Path) -> None:
    path = tmp_path / "flat.asc"
    synth_trace(path, 0.0, duration=2.0, bump=False)
    r = analyze.analyze_trace(path)
    assert r.event is None
    assert r.window == pytest.approx((0.0, float(r.distance[-1])))
    assert any("whole trace" in w for w in r.warnings)
    assert r.kpis["rms_acc_error"] < 0.01


def test_missing_required_signal_is_an_error(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "noimu.log"
    synth_trace(path, 1.0, duration=1.0, imu=False)
    with pytest.raises(analyze.AnalysisError, match="AccelLongitudinal"):
        analyze.analyze_trace(path)
    assert main(["analyze", str(path)]) == 2
    assert "AccelLongitudinal" in capsys.readouterr().err


def test_hand_written_candump_file(tmp_path: Path) -> None:
    codec = Codec()
    t0 = 1797218275.991792
    lines = []
    for k in range(30):
        ts = t0 + 0.01 * k
        for msg in (codec.encode("WheelSpeeds", {"WheelSpeedFL": 30.0 + 0.01 * k,
                                                 "WheelSpeedFR": 30.0, "WheelSpeedRL": 29.0,
                                                 "WheelSpeedRR": 29.0}),
                    codec.encode("IMU_Accel", {"AccelLongitudinal": -0.25, "AccelLateral": 0,
                                               "AccelVertical": 0})):
            lines.append(f"({ts:.6f}) can0 {msg.arbitration_id:03X}#{msg.data.hex().upper()}")
    good = codec.encode("VCU_TorqueRequest", {"TorqueRequest": 1.5, "ComfortEnable": 1})
    corrupt = bytearray(good.data)
    corrupt[0] ^= 0xFF
    lines.append(f"({t0 + 0.3:.6f}) can0 100#{good.data.hex().upper()}")
    lines.append(f"({t0 + 0.31:.6f}) can0 100#{corrupt.hex().upper()}")  # bad CRC
    lines.append(f"({t0 + 0.32:.6f}) can0 7FF#0102")  # not in the DBC
    path = tmp_path / "candump-2026-12-14_040000.log"
    path.write_text("\n".join(lines) + "\n")
    trace = analyze.read_trace(path)
    assert trace.frames == 63
    assert trace.bad == Counter({"bad_crc": 1, "unknown_id": 1})
    stamps, fl = trace.series["WheelSpeeds.WheelSpeedFL"]
    assert stamps[0] == pytest.approx(t0) and fl[-1] == pytest.approx(30.29)
    assert trace.series["VCU_TorqueRequest.TorqueRequest"][1].tolist() == [1.5]
    grid = analyze.resample(trace)
    assert grid.t[1] == pytest.approx(0.01)
    assert grid.columns["VCU_TorqueRequest.TorqueRequest"][0] == 1.5  # held backwards


def test_zero_order_hold_resampling() -> None:
    series = {"A.x": (np.array([10.0, 10.025, 10.05]), np.array([1.0, 2.0, 3.0])),
              "B.y": (np.array([10.0 + 0.01 * k for k in range(8)]), np.arange(8.0))}
    grid = analyze.resample(analyze.DecodedTrace(Path("x"), series, 11, Counter()))
    assert grid.t0 == 10.0 and grid.t.size == 8
    assert grid.columns["A.x"].tolist() == [1, 1, 1, 2, 2, 3, 3, 3]
    assert grid.columns["B.y"].tolist() == list(range(8))  # stamped on the grid: no shift


def test_truncated_file_keeps_frames_with_warning(tmp_path: Path) -> None:
    path = tmp_path / "cut.log"
    path.write_text("(1.000000) can0 200#0000000000000000\nthis is not a frame\n")
    warnings: list[str] = []
    frames = list(analyze.iter_frames(path, warnings))
    assert len(frames) == 1 and warnings and "after 1 frames" in warnings[0]
