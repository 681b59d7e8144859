"""The pinned interface of the safety path: wire values, specification constants, and
immutability of the records passed between threads and cycles."""

from __future__ import annotations

import dataclasses

import pytest
from safety_support import CODEC, frame

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.common.e2e import COUNTER_MODULO, SCORE_LIMIT, SCORE_MAX
from gateway.common.messages import MessageSpec
from gateway.safety import FaultBit, LimiterState, SafetyInputs, SafetyState
from gateway.store import LatestValueStore, Sample


def test_counter_supervision_constants_are_the_reference_values() -> None:
    """AUTOSAR E2E Profile 1 counter 0..14; panda's MAX_WRONG_COUNTERS is 5 (and the score
    is clamped at twice that here)."""
    assert (COUNTER_MODULO, SCORE_LIMIT, SCORE_MAX) == (15, 5, 10)


def test_fault_bits_on_the_wire() -> None:
    """GW_Status.FaultBits: the VCU reads them by position (the DBC refers to FaultBit)."""
    expected = {"WHEEL_SPEED": 0, "SUSPENSION": 1, "GPS": 2, "TORQUE_REQUEST": 3,
                "INVERTER": 4, "E2E": 5, "SOLVER": 6, "OVERRUN": 7, "LOCALISATION": 8,
                "TX": 9, "INVERTER_FAULT": 10, "BAD_FRAME": 11}
    assert {b.name: int(b) for b in FaultBit if b} == {k: 1 << v for k, v in expected.items()}
    assert int(FaultBit.NONE) == 0


def test_frame_error_values_are_the_log_keys() -> None:
    assert {e.name: e.value for e in FrameError} == {
        "UNKNOWN_ID": "unknown_id", "WRONG_DLC": "wrong_dlc", "BAD_CRC": "bad_crc",
        "COUNTER_REPEATED": "counter_repeated", "COUNTER_JUMPED": "counter_jumped",
        "OUT_OF_RANGE": "out_of_range", "NOT_DATA": "not_data", "IMPLAUSIBLE": "implausible",
        "UNCONFIRMED": "unconfirmed"}


def test_records_are_frozen() -> None:
    store = LatestValueStore(RxChecker(CODEC))
    dec = store.put(frame("WheelSpeeds"), 0.0)
    assert isinstance(dec, Decoded)
    sample = store.get("WheelSpeeds")
    bad = BadFrame(FrameError.BAD_CRC, 1, None, "", 0.0)
    records: list[object] = [CODEC.table.by_name["WheelSpeeds"], dec, bad, sample,
                             SafetyInputs(FaultBit.NONE, True, 1.0), SafetyState(),
                             LimiterState()]
    assert [type(r) for r in records] == [MessageSpec, Decoded, BadFrame, Sample,
                                          SafetyInputs, SafetyState, LimiterState]
    for rec in records:
        # a frozen dataclass, or a named tuple (the records built for every frame)
        fields = getattr(rec, "_fields", None)
        name = fields[0] if fields else dataclasses.fields(rec)[0].name  # type: ignore[arg-type]
        with pytest.raises(AttributeError):  # FrozenInstanceError is one
            setattr(rec, name, None)
