"""`quadgw identify`: JSON shape, the config fragment, the plot, exit 2 without excitation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
import pytest

from gateway.cli import main
from gateway.common.codec import Codec
from gateway.config import load_config
from gateway.tools.study import MODEL_PRESET_DIR

DT = 0.01


def _write_trace(path: Path, u_req: np.ndarray, corr: np.ndarray, delay_steps: int,
                 lag: float) -> None:
    """A candump trace of request, correction and the torque of a delayed lag."""
    codec = Codec()
    a = math.exp(-DT / lag)
    y = float(u_req[0])
    total = u_req + corr
    writer = can.Logger(str(path))
    try:
        for k in range(len(u_req)):
            t = round(k * DT, 6)
            if k:
                y = a * y + (1 - a) * float(total[max(k - 1 - delay_steps, 0)])
            writer.on_message_received(codec.encode("VCU_TorqueRequest", {
                "TorqueRequest": round(float(u_req[k]), 2), "ComfortEnable": 1}, timestamp=t))
            writer.on_message_received(codec.encode("INV_Feedback", {
                "InverterState": 2, "CorrectionApplied": 1, "TorqueActual": round(y, 2),
                "MotorSpeed": 100.0}, timestamp=t))
            writer.on_message_received(codec.encode("GW_TorqueCorrection", {
                "TorqueCorrection": round(float(corr[k]), 2), "CorrectionActive": 1},
                timestamp=t))
    finally:
        writer.stop()


@pytest.fixture
def excited(tmp_path: Path) -> Path:
    n = 400
    req = np.where(np.arange(n) >= 50, 30.0, 0.0)
    corr = np.where((np.arange(n) >= 250) & (np.arange(n) < 290), -8.0, 0.0)
    path = tmp_path / "tipin.log"
    _write_trace(path, req, corr, delay_steps=10, lag=0.15)
    return path


def test_json_shape_and_figures(excited: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(excited), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"delay_s", "lag_s", "delay_ci_s", "lag_ci_s", "events", "fit_rmse_nm"} <= set(out)
    assert out["delay_s"] == pytest.approx(0.10, abs=2e-3)
    assert out["lag_s"] == pytest.approx(0.15, rel=0.03)
    assert len(out["events"]) == 2  # the tip-in and the correction pulse
    lo, hi = out["delay_ci_s"]
    assert lo <= out["delay_s"] <= hi
    assert out["fit_rmse_nm"] < 0.05


def test_write_config_is_accepted_and_plot(excited: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    frag, png = tmp_path / "ident.yaml", tmp_path / "fig25.png"
    assert main(["identify", str(excited), "--write-config", str(frag), "--plot",
                 str(png)]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[1].startswith("delay_s: 0.10")
    cfg = load_config(frag)
    latency = cfg.identification.latency_s
    assert cfg.controller.nmpc.delay_s == pytest.approx(0.10 + latency, abs=2e-3)
    assert cfg.controller.model.motor_lag == pytest.approx(0.15, rel=0.03)
    assert png.stat().st_size > 10_000


def test_no_excitation_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cruise.log"
    _write_trace(path, np.full(300, 12.0), np.zeros(300), delay_steps=10, lag=0.15)
    frag = tmp_path / "none.yaml"
    assert main(["identify", str(path), "--json", "--write-config", str(frag)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and not frag.exists()
    assert len(cap.err.strip().splitlines()) == 1 and "no usable excitation" in cap.err


def test_unreadable_trace_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(tmp_path / "missing.log")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_online_identification_gives_the_reduction_back_from_the_second_lap() -> None:
    """On a plant whose pure delay is 20 ms longer than the configured one, the looped
    zebra-bump run with identification on reaches, from its second lap, at least 80 % of
    the reduction the NMPC gets on the nominal plant; with the configured delay kept, it
    gets far less (the identification is what makes the difference)."""
    from gateway.tools.bench_identify import bench_online

    # the rigid controller, which a wrong delay harms (the packaged one: the next test)
    out = bench_online(load_config(MODEL_PRESET_DIR / "rigid.yaml"), plant_delay_s=0.12,
                       laps=2)
    nominal = out["reduction_pct_nominal_plant_configured_delay"]
    assert nominal > 10.0
    assert out["reduction_pct_this_plant_configured_delay"] < 0.6 * nominal
    assert out["min_share_of_nominal_from_lap_2_pct"] >= 80.0
    assert out["compensated_delay_end_s"] == pytest.approx(0.15, abs=0.005)
    assert out["estimate_history"][-1]["confident"]


def test_the_packaged_controller_follows_the_identified_delay_and_keeps_its_reduction() -> None:
    """The lash-aware controller compensates the identified delay plus its own 10 ms
    (the drivetrain's take-up is in its model), and from the second lap keeps at least
    80 % of what it gets on the nominal plant."""
    from gateway.tools.bench_identify import bench_online

    out = bench_online(load_config(), plant_delay_s=0.12, laps=2)
    assert out["reduction_pct_nominal_plant_configured_delay"] > 5.0
    assert out["compensated_delay_end_s"] == pytest.approx(0.13, abs=0.005)
    assert out["min_share_of_nominal_from_lap_2_pct"] >= 80.0
