"""Codec and receive checks, class by class: what is refused, why, and what is counted."""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import can
import pytest
from safety_support import CODEC, DB, dbc_values, frame, midrange, raw_frame, resign

from dbc import DBC_PATH
from gateway.common.codec import BadFrame, Codec, CodecError, Decoded, FrameError, RxChecker
from gateway.common.e2e import crc8_reference

TQ = "VCU_TorqueRequest"
TQ_ID = CODEC.table.by_name[TQ].frame_id


def _bad(res: Decoded | BadFrame) -> BadFrame:
    assert isinstance(res, BadFrame), res
    return res


def test_encode_protected_sets_counter_and_crc() -> None:
    codec = Codec(DBC_PATH)
    msg = codec.encode(TQ, {"TorqueRequest": 12.5, "ComfortEnable": 1}, timestamp=3.5)
    assert msg.arbitration_id == TQ_ID and not msg.is_extended_id
    assert msg.dlc == 8 and len(msg.data) == 8 and msg.timestamp == 3.5
    assert msg.data[0] == crc8_reference(TQ_ID, msg.data)
    decoded = dbc_values(TQ_ID, msg.data)
    assert decoded["AliveCounter"] == 0 and decoded["TorqueRequest"] == 12.5


def test_encode_counts_per_message_and_explicit_counter_is_not_remembered() -> None:
    codec = Codec()
    vals = midrange(TQ)
    counters = [dbc_values(TQ_ID, codec.encode(TQ, vals).data)["AliveCounter"]
                for _ in range(3)]
    assert counters == [0, 1, 2]
    explicit = codec.encode(TQ, vals, counter=9)
    assert dbc_values(TQ_ID, explicit.data)["AliveCounter"] == 9
    assert dbc_values(TQ_ID, codec.encode(TQ, vals).data)["AliveCounter"] == 3
    inv = codec.encode("INV_Feedback", midrange("INV_Feedback"))
    assert dbc_values(inv.arbitration_id, inv.data)["AliveCounter"] == 0


def test_encode_unprotected_is_plain_cantools() -> None:
    vals = midrange("WheelSpeeds")
    msg = CODEC.encode("WheelSpeeds", vals, counter=5)  # ignored: no counter in the frame
    assert bytes(msg.data) == DB.encode_message("WheelSpeeds", vals)


def test_encode_refuses_unknown_message() -> None:
    with pytest.raises(CodecError, match=r"^unknown message 'NoSuchMessage'$"):
        CODEC.encode("NoSuchMessage", {})


@pytest.mark.parametrize(("name", "values", "counter"), [
    (TQ, {"TorqueRequest": 61.0, "ComfortEnable": 1}, None),  # out of range
    (TQ, {"ComfortEnable": 1}, None),  # a signal missing
    (TQ, {"TorqueRequest": 1.0, "ComfortEnable": 1}, 15),  # counter 15 is never sent
])
def test_encode_refuses(name: str, values: dict[str, float], counter: int | None) -> None:
    with pytest.raises(CodecError, match=rf"^{name}: .+") as err:
        CODEC.encode(name, values, counter=counter)
    assert err.value.__cause__ is not None


def test_encode_default_timestamp_is_zero() -> None:
    assert CODEC.encode("WheelSpeeds", midrange("WheelSpeeds")).timestamp == 0.0


def test_dbc_is_loaded_strictly(tmp_path: Path) -> None:
    """A DBC with overlapping signals is refused at start-up, not decoded wrongly."""
    dbc = tmp_path / "overlap.dbc"
    dbc.write_text('VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 100 Bad: 2 A\n'
                   ' SG_ One : 0|16@1+ (1,0) [0|0] "" A\n SG_ Two : 8|8@1+ (1,0) [0|0] "" A\n')
    with pytest.raises(Exception, match="overlap"):
        Codec(dbc)


def test_decode_stamps_with_now_or_the_frame_time() -> None:
    msg = frame("WheelSpeeds", timestamp=2.0)
    assert CODEC.decode(msg).timestamp == 2.0
    assert CODEC.decode(msg, now=5.0).timestamp == 5.0
    res = CODEC.decode(msg)
    assert isinstance(res, Decoded) and res.name == "WheelSpeeds"
    assert all(type(v) is float for v in res.values.values())
    assert set(res.values) == {s.name for s in DB.get_message_by_name("WheelSpeeds").signals}


def test_decode_does_not_supervise_counters() -> None:
    msg = frame(TQ, counter=4)
    assert isinstance(CODEC.decode(msg), Decoded) and isinstance(CODEC.decode(msg), Decoded)


def test_not_data() -> None:
    good = frame(TQ)
    for flags in ({"error": True}, {"remote": True}):
        res = _bad(CODEC.decode(raw_frame(TQ_ID, bytes(good.data), **flags), now=1.0))
        assert res.kind is FrameError.NOT_DATA and res.name is None
        assert res.detail == "error or remote frame"
        assert res.frame_id == TQ_ID and res.timestamp == 1.0


def test_unknown_and_extended_ids() -> None:
    res = _bad(CODEC.decode(raw_frame(0x7FF, bytes(8)), now=1.0))
    assert res.kind is FrameError.UNKNOWN_ID and res.detail == "id 0x7FF" and res.name is None
    good = frame(TQ)
    res = _bad(CODEC.decode(raw_frame(TQ_ID, bytes(good.data), extended=True)))
    assert res.kind is FrameError.UNKNOWN_ID and res.detail == "extended id 0x100"


@pytest.mark.parametrize(("length", "dlc"), [(7, 7), (7, 8), (8, 7), (0, 0), (8, 9)])
def test_wrong_dlc(length: int, dlc: int) -> None:
    good = bytes(frame(TQ).data) + bytes(1)
    res = _bad(CODEC.decode(raw_frame(TQ_ID, good[:length], dlc=dlc)))
    assert res.kind is FrameError.WRONG_DLC and res.name == TQ
    assert res.detail == f"dlc {dlc} len {length}, expected 8"


def test_bad_crc_every_bit_of_every_byte() -> None:
    good = bytes(frame(TQ).data)
    for i in range(8):
        for bit in range(8):
            data = bytearray(good)
            data[i] ^= 1 << bit
            res = _bad(CODEC.decode(raw_frame(TQ_ID, bytes(data))))
            assert res.kind is FrameError.BAD_CRC, (i, bit)
    res = _bad(CODEC.decode(raw_frame(TQ_ID, bytes((good[0] ^ 0xFF,)) + good[1:])))
    assert res.detail == f"crc 0x{good[0] ^ 0xFF:02X}, expected 0x{good[0]:02X}"


def test_bad_crc_of_other_id() -> None:
    """The DataID is in the CRC: a valid frame of another message under this id fails."""
    inv = frame("INV_Feedback")
    assert _bad(CODEC.decode(raw_frame(TQ_ID, bytes(inv.data)))).kind is FrameError.BAD_CRC


def _raw(name: str, signal: str, raw: int) -> bytes:
    """A frame of `name` with `signal` at a raw value (everything else mid-range)."""
    msg = DB.get_message_by_name(name)
    sig = msg.get_signal_by_name(signal)
    vals = dbc_values(msg.frame_id, frame(name).data)
    data = bytearray(msg.encode({**vals, signal: 0}, scaling=True, strict=False))
    start = sig.start if sig.byte_order == "little_endian" else None
    assert start is not None, "little-endian signals only"
    word = int.from_bytes(data, "little")
    mask = (1 << sig.length) - 1
    word = (word & ~(mask << start)) | ((raw & mask) << start)
    out = word.to_bytes(len(data), "little")
    return resign(msg.frame_id, out) if CODEC.table.by_name[name].protected else out


@pytest.mark.parametrize(("name", "signal"), [
    (TQ, "TorqueRequest"), ("WheelSpeeds", "WheelSpeedFL"), ("INV_Feedback", "InverterState"),
    ("GW_TorqueCorrection", "TorqueCorrection"), ("SuspensionTravel", "SuspTravelRR")])
def test_range_limits_are_inclusive_and_one_lsb_beyond_is_refused(name: str,
                                                                  signal: str) -> None:
    sig = DB.get_message_by_name(name).get_signal_by_name(signal)
    assert sig.minimum is not None and sig.maximum is not None
    fid = CODEC.table.by_name[name].frame_id
    hi, lo = round(sig.maximum / sig.scale), round(sig.minimum / sig.scale)
    for raw, ok in ((hi, True), (lo, True), (hi + 1, False), (lo - 1, False)):
        if lo - 1 < 0 and not sig.is_signed and raw < 0:
            continue
        res = CODEC.decode(raw_frame(fid, _raw(name, signal, raw)))
        if ok:
            assert isinstance(res, Decoded) and res.values[signal] == pytest.approx(raw * sig.scale)
        else:
            bad = _bad(res)
            assert bad.kind is FrameError.OUT_OF_RANGE
            assert bad.detail == (f"{signal}={raw * sig.scale:g} outside "
                                  f"[{sig.minimum:g}, {sig.maximum:g}]")


def test_the_first_signal_out_of_range_is_reported() -> None:
    fid = CODEC.table.by_name["WheelSpeeds"].frame_id
    data = struct.pack("<4h", 0, 32001, 0, -32001)  # FR and RR beyond +-160 rad/s
    bad = _bad(CODEC.decode(raw_frame(fid, data)))
    assert bad.kind is FrameError.OUT_OF_RANGE
    assert bad.detail.startswith("WheelSpeedFR=160.005 outside")


def test_signal_without_range_is_not_range_checked(tmp_path: Path) -> None:
    dbc = tmp_path / "free.dbc"
    dbc.write_text('VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 100 Free: 2 A\n'
                   ' SG_ Any : 0|16@1- (1,0) [0|0] "" A\n')
    codec = Codec(dbc)
    for raw in (-32768, 32767, 0):
        res = codec.decode(raw_frame(100, raw.to_bytes(2, "little", signed=True)))
        assert isinstance(res, Decoded) and res.values["Any"] == raw


def test_checker_counts_and_logs_every_class(caplog: pytest.LogCaptureFixture) -> None:
    rx = RxChecker(CODEC, log_interval_s=0.0)
    assert rx.spec(TQ) is CODEC.table.by_name[TQ]
    caplog.set_level(logging.WARNING, logger="quadgw.codec")
    rx.check(frame(TQ, counter=0), 0.0)
    rx.check(raw_frame(0x7FF, bytes(8)), 0.0)
    rx.check(raw_frame(TQ_ID, bytes(3)), 0.0)
    assert rx.stats.good == 1 and rx.stats.bad_total == 2
    assert rx.stats.bad[FrameError.UNKNOWN_ID] == 1 and rx.stats.bad[FrameError.WRONG_DLC] == 1
    assert set(rx.stats.bad) == set(FrameError) - {FrameError.UNCONFIRMED}  # held, not bad
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("quadgw.codec", logging.WARNING, "bad frame kind=unknown_id id=0x7FF detail=\"id 0x7FF\""
         " count=1"),
        ("quadgw.codec", logging.WARNING, "bad frame kind=wrong_dlc id=0x100 detail=\"dlc 3 len 3,"
         " expected 8\" count=1")]


def test_checker_logs_each_class_at_most_every_5_s(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="quadgw.codec")
    rx = RxChecker(CODEC)
    clock = [0.0]
    rx._rlog._clock = lambda: clock[0]  # the log's own clock (private: no public hook)
    for t in (0.0, 4.9, 5.0):
        clock[0] = t
        rx.check(raw_frame(0x7FF, bytes(8)), t)
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2 and messages[1].endswith("count=3 suppressed=1")


def test_checker_survives_a_decoder_error(monkeypatch: pytest.MonkeyPatch) -> None:
    rx = RxChecker(CODEC)

    def boom(msg: can.Message, now: float) -> None:
        raise RuntimeError("broken decoder")

    monkeypatch.setattr(rx.codec, "_decode", boom)
    res = _bad(rx.check(frame(TQ), 2.0))
    assert res.kind is FrameError.OUT_OF_RANGE and res.detail == "decoder error: broken decoder"
    assert res.frame_id == TQ_ID and res.timestamp == 2.0
    assert rx.stats.bad[FrameError.OUT_OF_RANGE] == 1 and rx.stats.good == 0
