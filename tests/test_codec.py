"""Codec: round trip of every message, and each class of bad frame detected and counted."""

from __future__ import annotations

import math
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.common.codec import (
    BadFrame,
    Codec,
    CodecError,
    Decoded,
    FrameError,
    RxChecker,
    load_dbc,
)
from gateway.common.e2e import COUNTER_MODULO, crc8

_CODEC = Codec()


def _midrange(codec: Codec, name: str) -> dict[str, float]:
    """A value for every non-protection signal, a third of the way into its range."""
    out: dict[str, float] = {}
    for sig in codec.db.get_message_by_name(name).signals:
        if sig.name in ("CRC", "AliveCounter"):
            continue
        lo, hi = float(sig.minimum), float(sig.maximum)
        raw = round((lo + (hi - lo) / 3.0 - sig.offset) / sig.scale)
        out[sig.name] = raw * sig.scale + sig.offset
    return out


@pytest.fixture()
def codec() -> Codec:
    return Codec()


def test_crc_check_value() -> None:
    from crccheck.crc import Crc8SaeJ1850

    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B
    # DataID enters the CRC: the same payload under another id gives another CRC
    assert crc8(0x100, bytes(8)) != crc8(0x110, bytes(8))


def test_round_trip_every_message(codec: Codec) -> None:
    rx = RxChecker(codec)
    for spec in codec.table:
        values = _midrange(codec, spec.name)
        msg = codec.encode(spec.name, values)
        assert msg.arbitration_id == spec.frame_id and msg.dlc == spec.dlc
        out = rx.check(msg, 1.0)
        assert isinstance(out, Decoded), out
        for key, val in values.items():
            sig = codec.db.get_message_by_name(spec.name).get_signal_by_name(key)
            assert out.values[key] == pytest.approx(val, abs=sig.scale / 2), key
    assert rx.stats.good == len(codec.table) and rx.stats.bad_total == 0


def test_counter_increments_and_wraps(codec: Codec) -> None:
    seen = [int(codec.decode(codec.encode("GW_TorqueCorrection", {
        "TorqueCorrection": 1.0, "CorrectionActive": 1})).values["AliveCounter"])  # type: ignore[union-attr]
        for _ in range(2 * COUNTER_MODULO)]
    assert seen[:COUNTER_MODULO] == list(range(COUNTER_MODULO))
    assert seen[COUNTER_MODULO:] == list(range(COUNTER_MODULO))


def _torque_request(codec: Codec, **kw: float) -> can.Message:
    return codec.encode("VCU_TorqueRequest", {"TorqueRequest": 5.0, "ComfortEnable": 1}, **kw)


def _kind(result: Decoded | BadFrame) -> FrameError | None:
    return result.kind if isinstance(result, BadFrame) else None


def test_unknown_id(codec: Codec) -> None:
    rx = RxChecker(codec)
    assert _kind(rx.check(can.Message(arbitration_id=0x7FF, data=bytes(8)), 0)) \
        is FrameError.UNKNOWN_ID
    ext = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True)
    assert _kind(rx.check(ext, 0)) is FrameError.UNKNOWN_ID
    assert rx.stats.bad[FrameError.UNKNOWN_ID] == 2


def test_wrong_dlc(codec: Codec) -> None:
    rx = RxChecker(codec)
    msg = _torque_request(codec)
    short = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data[:5]),
                        is_extended_id=False)
    assert _kind(rx.check(short, 0)) is FrameError.WRONG_DLC
    assert rx.stats.bad[FrameError.WRONG_DLC] == 1


def test_bad_crc(codec: Codec) -> None:
    rx = RxChecker(codec)
    msg = _torque_request(codec)
    msg.data[0] ^= 0x01
    assert _kind(rx.check(msg, 0)) is FrameError.BAD_CRC
    msg.data[0] = 0
    assert _kind(rx.check(msg, 0)) in (FrameError.BAD_CRC, None)
    assert rx.stats.bad[FrameError.BAD_CRC] >= 1


def test_counter_repeated_and_jumped(codec: Codec) -> None:
    rx = RxChecker(codec)
    first = _torque_request(codec, counter=3)
    assert isinstance(rx.check(first, 0.00), Decoded)
    assert _kind(rx.check(_torque_request(codec, counter=3), 0.01)) is FrameError.COUNTER_REPEATED
    assert _kind(rx.check(_torque_request(codec, counter=7), 0.02)) is FrameError.COUNTER_JUMPED
    assert isinstance(rx.check(_torque_request(codec, counter=8), 0.03), Decoded)
    assert rx.stats.bad[FrameError.COUNTER_REPEATED] == 1
    assert rx.stats.bad[FrameError.COUNTER_JUMPED] == 1


def test_counter_score_invalidates_then_recovers(codec: Codec) -> None:
    rx = RxChecker(codec)
    t = 0.0
    for _ in range(8):  # replay the same frame: every one after the first is wrong
        rx.check(_torque_request(codec, counter=1), t)
        t += 0.01
    # a correct sequence is still refused until the score has fallen below the limit
    results = []
    for c in range(2, 14):
        results.append(rx.check(_torque_request(codec, counter=c), t))
        t += 0.01
    assert isinstance(results[0], BadFrame)
    assert isinstance(results[-1], Decoded)


def test_out_of_range(codec: Codec) -> None:
    rx = RxChecker(codec)
    spec = codec.table.by_name["WheelSpeeds"]
    raw = int(161 / 0.005)  # 161 rad/s > the DBC maximum of 160
    data = raw.to_bytes(2, "little", signed=True) + bytes(6)
    msg = can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False)
    assert _kind(rx.check(msg, 0)) is FrameError.OUT_OF_RANGE


def test_error_and_remote_frames(codec: Codec) -> None:
    rx = RxChecker(codec)
    assert _kind(rx.check(can.Message(arbitration_id=0x100, is_error_frame=True), 0)) \
        is FrameError.NOT_DATA
    assert _kind(rx.check(can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8), 0)) \
        is FrameError.NOT_DATA


def test_encode_rejects_bad_input(codec: Codec) -> None:
    with pytest.raises(CodecError):
        codec.encode("NoSuchMessage", {})
    with pytest.raises(CodecError):
        codec.encode("GW_TorqueCorrection", {"TorqueCorrection": 99.0, "CorrectionActive": 1})


def test_table_crc_matches_crccheck() -> None:
    import random

    from gateway.common.e2e import crc8_reference

    rnd = random.Random(7)
    for _ in range(500):
        fid = rnd.randrange(0x800)
        payload = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 9)))
        assert crc8(fid, payload) == crc8_reference(fid, payload)


# ---- the precompiled layouts, against cantools ------------------------------------------

_FAST = sorted(_CODEC._fast)


def test_every_message_is_precompiled(codec: Codec) -> None:
    """Both byte orders: the GPS logger's frames are big-endian, the others little."""
    assert set(_FAST) == {m.name for m in codec.db.messages}
    assert {codec._fast[n].order for n in _FAST} == {"little", "big"}
    assert codec._fast["VBOX_RTK_LAT"].order == "big"


@pytest.mark.parametrize("name", _FAST)
@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_layout_decode_equals_cantools(name: str, payload: bytes) -> None:
    codec = _CODEC
    msg_def = codec.db.get_message_by_name(name)
    data = payload[:msg_def.length]
    ref = msg_def.decode(data, decode_choices=False, scaling=True)
    got = codec._fast[name].decode(data)
    assert got == {k: float(v) for k, v in ref.items()}
    assert all(type(v) is float for v in got.values())


@pytest.mark.parametrize("name", _FAST)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_layout_encode_equals_cantools(name: str, data: st.DataObject) -> None:
    msg_def = _CODEC.db.get_message_by_name(name)
    values = {s.name: data.draw(st.floats(float(s.minimum), float(s.maximum)), s.name)
              for s in msg_def.signals}
    got = _CODEC._fast[name].encode(values)
    assert got is not None and bytes(got) == msg_def.encode(values, strict=True)


def test_layout_declines_what_it_does_not_take(codec: Codec) -> None:
    layout = codec._fast["WheelSpeeds"]
    vals = _midrange(codec, "WheelSpeeds")
    assert layout.encode({**vals, "WheelSpeedFL": 161.0}) is None  # out of range
    assert layout.encode({k: v for k, v in vals.items() if k != "WheelSpeedFL"}) is None
    assert layout.encode({**vals, "Other": 0.0}) is None


@pytest.mark.parametrize("name", _FAST)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_saturated_encode_equals_encode_of_held_values(name: str, data: st.DataObject) -> None:
    """Values beyond the DBC range (sensor saturation) are sent as its ends: the frame is
    `encode`'s of the held values, counter and CRC included."""
    codec = Codec()
    msg_def = codec.db.get_message_by_name(name)
    e2e = {"AliveCounter", "CRC"}
    values = {}
    for s in msg_def.signals:
        if s.name not in e2e:
            lo, hi = float(s.minimum), float(s.maximum)
            span = hi - lo or 1.0
            values[s.name] = data.draw(st.floats(lo - span, hi + span), s.name)
    counter = data.draw(st.integers(0, 14), "counter")
    held = {k: min(max(v, float(msg_def.get_signal_by_name(k).minimum)),
                   float(msg_def.get_signal_by_name(k).maximum)) for k, v in values.items()}
    spec = codec.table.by_name[name]
    ref = codec.encode(name, held, timestamp=1.5, counter=counter if spec.protected else None)
    got = codec.encode_saturated(name, values, 1.5, counter)
    assert bytes(got.data) == bytes(ref.data)
    assert (got.arbitration_id, got.dlc, got.timestamp) == (ref.arbitration_id, ref.dlc, 1.5)


def test_saturated_encode_refuses_what_encode_refuses(codec: Codec) -> None:
    vals = _midrange(codec, "WheelSpeeds")
    held = codec.encode_saturated("WheelSpeeds", {**vals, "WheelSpeedFL": 1e9}, 0.0)
    assert held.data == codec.encode("WheelSpeeds", {**vals, "WheelSpeedFL": 160.0}).data
    with pytest.raises(CodecError):  # not a number: no end of the range to hold it to
        codec.encode_saturated("WheelSpeeds", {**vals, "WheelSpeedFL": math.nan}, 0.0)
    with pytest.raises(CodecError):
        codec.encode_saturated("WheelSpeeds", {k: v for k, v in vals.items()
                                               if k != "WheelSpeedFL"}, 0.0)
    with pytest.raises(CodecError):
        codec.encode_saturated("WheelSpeeds", {**vals, "Other": 0.0}, 0.0)
    renamed = {("Other" if k == "WheelSpeedFL" else k): v for k, v in vals.items()}
    with pytest.raises(CodecError):  # as many values as signals, one of them unknown
        codec.encode_saturated("WheelSpeeds", renamed, 0.0)
    with pytest.raises(CodecError):
        codec.encode_saturated("NoSuchMessage", {}, 0.0)


def test_layouts_only_where_every_value_in_range_packs(tmp_path: Path) -> None:
    dbc = tmp_path / "kinds.dbc"
    dbc.write_text(
        'VERSION ""\nNS_ :\nBS_:\nBU_: A\n'
        'BO_ 100 Wide: 2 A\n SG_ W : 0|8@1+ (1,0) [0|300] "" A\n'
        'BO_ 101 Open: 2 A\n SG_ O : 0|8@1+ (1,0) [0|0] "" A\n'
        'BO_ 102 Motorola: 2 A\n SG_ M : 7|8@0+ (1,0) [0|255] "" A\n'
        'BO_ 103 Signed: 2 A\n SG_ S : 0|8@1- (0.5,0) [-64|63.5] "" A\n'
        'BO_ 104 Float: 4 A\n SG_ F : 0|32@1- (1,0) [-1|1] "" A\n'
        'BO_ 105 Mixed: 2 A\n SG_ L : 0|4@1+ (1,0) [0|15] "" A\n'
        ' SG_ B : 15|4@0+ (1,0) [0|15] "" A\n'
        'BO_ 106 Wide_BE: 3 A\n SG_ X : 11|12@0- (1,0) [-2048|2047] "" A\n'
        'SIG_VALTYPE_ 104 F : 1;\n')
    codec = Codec(dbc)
    assert sorted(codec._fast) == ["Motorola", "Signed", "Wide_BE"]
    msg_def = codec.db.get_message_by_name("Wide_BE")  # a signal across byte boundaries
    for x in (-2048, -1, 0, 1, 1234, 2047):
        ref = msg_def.encode({"X": x}, strict=True)
        assert bytes(codec._fast["Wide_BE"].encode({"X": float(x)}) or b"") == ref
        assert codec._fast["Wide_BE"].decode(ref) == {"X": float(x)}


def test_dbc_parsed_once_per_version_of_its_file(tmp_path: Path) -> None:
    dbc = tmp_path / "one.dbc"
    text = 'VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 100 One: 2 A\n SG_ X : 0|16@1- (1,0) [0|0] "" A\n'
    dbc.write_text(text)
    first = load_dbc(dbc)
    assert load_dbc(dbc) is first and Codec(dbc).db is first  # parsed once
    dbc.write_text(text.replace("BO_ 100 One", "BO_ 101 Other"))
    second = Codec(dbc).db  # the file changed: parsed again
    assert second is not first and [m.name for m in second.messages] == ["Other"]


@settings(max_examples=300, deadline=None)
@given(value=st.floats(-30.0, 30.0))
def test_carried_is_what_a_receiver_decodes(value: float) -> None:
    """`carried` gives the value a frame of that value decodes to, by the DBC's scale."""
    msg = _CODEC.encode("GW_TorqueCorrection", {"TorqueCorrection": value,
                                                "CorrectionActive": 1})
    got = _CODEC.decode(msg)
    assert isinstance(got, Decoded)
    carried = _CODEC.carried("GW_TorqueCorrection", "TorqueCorrection", value)
    assert carried == got.values["TorqueCorrection"]
    assert abs(carried - value) <= 0.005 + 1e-12


def test_carried_unknown_signal(codec: Codec) -> None:
    with pytest.raises(CodecError, match=r"GW_TorqueCorrection\.Nope"):
        codec.carried("GW_TorqueCorrection", "Nope", 1.0)
