"""The message table: rows from the DBC only, timeouts, protection, senders, receivers."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import cantools
import pytest
from safety_support import CODEC, DB

from gateway.common.messages import PROTECTION_SIGNALS, TIMEOUT_PERIODS, MessageTable

PROTECTED = {"VCU_TorqueRequest", "INV_Feedback", "GW_TorqueCorrection", "GW_Status"}


def test_rows_are_the_dbc_messages() -> None:
    table = CODEC.table
    assert len(table) == len(DB.messages) == len(table.by_id) == len(table.by_name)
    assert [s.frame_id for s in table] == sorted(m.frame_id for m in DB.messages)
    for m in DB.messages:
        spec = table.by_id[m.frame_id]
        assert table.by_name[m.name] is spec
        assert (spec.name, spec.dlc, spec.senders) == (m.name, m.length, tuple(m.senders))
        assert spec.signals == tuple(s.name for s in m.signals)
        assert spec.period_s == (m.cycle_time or 0) / 1000 > 0
        assert spec.timeout_s == round(spec.period_s * TIMEOUT_PERIODS, 9)


def test_protected_messages() -> None:
    assert {"AliveCounter", "CRC"} == PROTECTION_SIGNALS
    assert {s.name for s in CODEC.table if s.protected} == PROTECTED


def test_sent_and_received_by() -> None:
    table = CODEC.table
    assert [s.name for s in table.sent_by("GW")] == ["GW_TorqueCorrection", "GW_Status",
                                                     "GW_Ident"]
    received = table.received_by("GW")
    assert [s.frame_id for s in received] == sorted(s.frame_id for s in received)
    assert {s.name for s in received} == {m.name for m in DB.messages} - {
        "GW_TorqueCorrection", "GW_Status", "GW_Ident"}
    assert table.sent_by("NOBODY") == ()


def test_timeout_periods_and_missing_cycle_time(tmp_path: Path) -> None:
    assert TIMEOUT_PERIODS == 3.0
    table = MessageTable(DB, timeout_periods=5.0)
    assert table.by_name["WheelSpeeds"].timeout_s == pytest.approx(0.05)
    dbc = tmp_path / "t.dbc"
    dbc.write_text('VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 101 Half: 1 A\n'
                   ' SG_ AliveCounter : 0|4@1+ (1,0) [0|14] "" A\n'
                   ' SG_ Other : 4|4@1+ (1,0) [0|15] "" A\n')
    db = cast(cantools.database.can.Database, cantools.database.load_file(str(dbc)))
    spec = MessageTable(db).by_id[101]
    assert spec.period_s == 0.0 and spec.timeout_s == 0.0
    assert not spec.protected  # a counter without a CRC is no protection


def test_dbc_limits_lie_on_the_raw_grid() -> None:
    """Every range limit is a whole number of steps from the offset, and the finest step is
    1e-7: a decoded value outside a range is a whole step (>= 1e-7) beyond it, so the 1e-9
    tolerance of the range check never decides anything (see MUTATION.md)."""
    for m in DB.messages:
        for s in m.signals:
            assert s.scale >= 1e-7, (m.name, s.name)
            for limit in (s.minimum, s.maximum):
                assert limit is not None
                steps = (limit - s.offset) / s.scale
                assert abs(steps - round(steps)) < 1e-6, (m.name, s.name, limit)
