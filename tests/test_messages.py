"""The message table is derived from the DBC and matches it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from dbc import DBC_PATH
from gateway.common.codec import Codec
from gateway.common.messages import TIMEOUT_PERIODS


def test_table_matches_dbc() -> None:
    db = cantools.database.load_file(str(DBC_PATH))
    table = Codec().table
    assert len(table) == len(db.messages)
    for m in db.messages:
        spec = table.by_id[m.frame_id]
        assert spec.name == m.name and spec.dlc == m.length
        assert m.cycle_time and spec.period_s == m.cycle_time / 1000
        assert spec.timeout_s == pytest.approx(spec.period_s * TIMEOUT_PERIODS)
        assert spec.senders == tuple(m.senders)


def test_required_messages_and_rates() -> None:
    table = Codec().table
    rates = {s.name: round(1 / s.period_s) for s in table}
    for name in ("WheelSpeeds", "SuspensionTravel", "VCU_TorqueRequest", "INV_Feedback",
                 "GW_TorqueCorrection", "IMU_Accel"):
        assert rates[name] == 100, name
    assert rates["GW_Status"] == 10
    for name in ("VBOX_1", "VBOX_2", "VBOX_RTK_LAT", "VBOX_RTK_LON"):
        assert rates[name] == 20
    protected = {s.name for s in table if s.protected}
    assert {"VCU_TorqueRequest", "INV_Feedback", "GW_TorqueCorrection"} <= protected
    assert {s.name for s in table.sent_by("GW")} == {"GW_TorqueCorrection", "GW_Status",
                                                   "GW_Ident"}


def test_dbc_resolutions() -> None:
    db = cantools.database.load_file(str(DBC_PATH))
    assert db.get_message_by_name("WheelSpeeds").get_signal_by_name("WheelSpeedFL").scale <= 0.01
    assert db.get_message_by_name("SuspensionTravel").get_signal_by_name(
        "SuspTravelRL").scale <= 0.1
    lat = db.get_message_by_name("VBOX_RTK_LAT").get_signal_by_name("LatitudeRTK")
    assert lat.scale * 1852.0 <= 0.01  # minutes -> metres: better than 1 cm


def test_cantools_dump_works() -> None:
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                         capture_output=True, text=True, check=True)
    assert "GW_TorqueCorrection" in out.stdout and "Cycle time:     10 ms" in out.stdout


def _choices(message: str, signal: str) -> dict[str, int]:
    db = cantools.database.load_file(str(DBC_PATH))
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    return {str(name): int(value) for value, name in sig.choices.items()}


def test_gateway_state_values_are_the_dbc_value_table() -> None:
    from gateway.safety import GwState

    assert {s.name.lower(): int(s) for s in GwState} == _choices("GW_Status", "GatewayState")


def test_fault_bits_are_the_dbc_value_table() -> None:
    from gateway.safety import FaultBit

    assert {b.name.lower(): int(b) for b in FaultBit if b and b.name} == _choices(
        "GW_Status", "FaultBits")


def test_faults_are_logged_by_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                   ) -> None:
    from gateway.cli import main
    from gateway.safety import FaultBit, fault_names

    assert fault_names(415) == ("WHEEL_SPEED|SUSPENSION|GPS|TORQUE_REQUEST|INVERTER|"
                                "OVERRUN|LOCALISATION")
    assert fault_names(FaultBit.NONE) == "NONE"
    cfg = tmp_path / "gw.yaml"
    cfg.write_text("controller:\n  kind: passive\nbus:\n  channel: faults-by-name\n")
    assert main(["run", "--config", str(cfg), "--duration", "0.1"]) == 0  # nothing on the bus
    lines = [ln for ln in capsys.readouterr().err.splitlines() if " faults bits=" in ln]
    assert lines and all("bits=WHEEL_SPEED|" in ln for ln in lines), lines


def test_inverter_fault_state_is_the_dbc_value() -> None:
    from gateway.core import INVERTER_FAULT_STATE

    assert _choices("INV_Feedback", "InverterState")["fault"] == INVERTER_FAULT_STATE
