"""E2E protection: the CRC against crccheck, and the alive-counter score case by case.

The counter supervision is modelled on openpilot's panda safety: the wrong-counter score
rises by one per wrong counter and falls by one per good one, clamped to [0, SCORE_MAX];
the message is invalid while the score is at or above SCORE_LIMIT. Each case has a test:
first, successor, wrap, replay (repeated), jump forwards and backwards, out-of-range
counter, threshold, clamp, recovery, timeout reset, independence of messages.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from crccheck.crc import Crc8SaeJ1850
from safety_support import CODEC, frame, resign

from gateway.common.codec import BadFrame, Codec, Decoded, FrameError, RxChecker
from gateway.common.e2e import (
    COUNTER_MODULO,
    SCORE_LIMIT,
    SCORE_MAX,
    CounterState,
    CounterVerdict,
    crc8,
    crc8_reference,
    next_counter,
)

V = CounterVerdict


def test_crc_published_check_value_and_parameters() -> None:
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B
    # DataID 0x3231 ("1", "2" little endian) followed by payload bytes 1.. = "3456789"
    assert crc8(0x3231, b"?3456789") == 0x4B
    assert crc8_reference(0x3231, b"?3456789") == 0x4B


def test_crc_table_matches_crccheck() -> None:
    rnd = random.Random(1)
    for fid in (0, 0x100, 0x110, 0x120, 0x130, 0x7FF, 0x1234):
        for byte in range(256):
            payload = bytes((0, byte))
            assert crc8(fid, payload) == crc8_reference(fid, payload)
        for n in range(9):
            payload = bytes(rnd.randrange(256) for _ in range(n))
            assert crc8(fid, payload) == crc8_reference(fid, payload)


def test_crc_covers_data_id_and_payload_but_not_byte0() -> None:
    base = bytes(range(8))
    assert crc8(0x100, base) == crc8(0x100, b"\xff" + base[1:])
    assert crc8(0x100, base) != crc8(0x101, base)  # low byte of the id
    assert crc8(0x100, base) != crc8(0x000, base)  # high byte of the id
    for i in range(1, 8):
        flipped = bytearray(base)
        flipped[i] ^= 0x01
        assert crc8(0x100, flipped) != crc8(0x100, base), i


def test_next_counter_counts_0_to_14_and_wraps() -> None:
    assert [next_counter(c) for c in range(COUNTER_MODULO)] == [*range(1, 15), 0]
    assert COUNTER_MODULO == 15


def _feed(state: CounterState, counters: list[int]) -> list[CounterVerdict]:
    return [state.update(c) for c in counters]


def test_first_then_successors_and_wrap_are_ok() -> None:
    st = CounterState()
    assert _feed(st, [13, 14, 0, 1]) == [V.FIRST, V.OK, V.OK, V.OK]
    assert st.score == 0 and st.valid and st.last == 1


def test_replayed_counter_is_repeated() -> None:
    st = CounterState()
    assert _feed(st, [4, 4, 4]) == [V.FIRST, V.REPEATED, V.REPEATED]
    assert st.score == 2 and st.last == 4


@pytest.mark.parametrize("jump", [6, 3, 0, 14])  # ahead by two or more, back, old frames
def test_jumping_counter_is_jumped_and_resynchronises(jump: int) -> None:
    st = CounterState(last=4)
    assert st.update(jump) is V.JUMPED and st.score == 1 and st.last == jump
    assert st.update(next_counter(jump)) is V.OK and st.score == 0


@pytest.mark.parametrize("bad", [15, 16, -1, 255])
def test_out_of_range_counter_is_invalid_and_not_taken_as_last(bad: int) -> None:
    st = CounterState(last=4)
    assert st.update(bad) is V.INVALID and st.score == 1 and st.last == 4
    assert st.update(5) is V.OK


def test_score_rises_per_wrong_falls_per_good_and_invalidates_at_the_limit() -> None:
    st = CounterState(last=0)
    for k in range(1, SCORE_LIMIT):
        st.update(st.last or 0)  # repeated
        assert st.score == k and st.valid
    st.update(st.last or 0)
    assert st.score == SCORE_LIMIT and not st.valid
    assert st.update(next_counter(st.last or 0)) is V.OK
    assert st.score == SCORE_LIMIT - 1 and st.valid


def test_score_is_clamped_at_both_ends() -> None:
    st = CounterState(last=0)
    for _ in range(3 * SCORE_MAX):
        st.update(0)
    assert st.score == SCORE_MAX
    # from the clamp, SCORE_MAX - SCORE_LIMIT + 1 good counters make it valid again
    for k in range(SCORE_MAX - SCORE_LIMIT + 1):
        assert not st.valid, k
        st.update(next_counter(st.last or 0))
    assert st.valid
    for _ in range(3 * SCORE_MAX):
        st.update(next_counter(st.last or 0))
    assert st.score == 0
    assert CounterState().update(3) is V.FIRST and CounterState(score=0).score == 0


def test_reset_forgets_the_last_counter_but_not_the_score() -> None:
    st = CounterState(last=7, score=3)
    st.reset()
    assert st.last is None and st.score == 3
    assert st.update(11) is V.FIRST and st.score == 2


# --- the same cases through the receive path (RxChecker) --------------------------------

NAME = "VCU_TorqueRequest"
TIMEOUT = CODEC.table.by_name[NAME].timeout_s


def _rx(rx: RxChecker, counter: int, t: float) -> Decoded | BadFrame:
    return rx.check(frame(NAME, counter=counter), t)


def _kind(res: Decoded | BadFrame) -> FrameError | None:
    return res.kind if isinstance(res, BadFrame) else None


def test_rx_replay_is_caught() -> None:
    rx = RxChecker(CODEC)
    msg = frame(NAME, counter=9)
    assert isinstance(rx.check(msg, 0.00), Decoded)
    res = rx.check(msg, 0.01)
    assert isinstance(res, BadFrame) and res.kind is FrameError.COUNTER_REPEATED
    assert res.name == NAME and res.frame_id == msg.arbitration_id and res.detail == "counter 9"
    assert rx.counters[NAME].score == 1


def test_rx_jump_and_stale_replay_are_caught() -> None:
    rx = RxChecker(CODEC)
    assert isinstance(_rx(rx, 2, 0.00), Decoded)
    assert _kind(_rx(rx, 5, 0.01)) is FrameError.COUNTER_JUMPED  # two lost frames
    assert _kind(_rx(rx, 6, 0.02)) is None
    assert _kind(_rx(rx, 2, 0.03)) is FrameError.COUNTER_JUMPED  # replay of an old frame
    assert rx.stats.bad[FrameError.COUNTER_JUMPED] == 2 and rx.stats.good == 2


def test_rx_score_invalidates_good_counters_until_it_falls() -> None:
    rx = RxChecker(CODEC)
    t, c = 0.0, 0
    assert isinstance(_rx(rx, c, t), Decoded)
    for _ in range(SCORE_MAX + 2):  # a stuck sender: the score climbs to its clamp
        t += 0.01
        assert _kind(_rx(rx, c, t)) is FrameError.COUNTER_REPEATED
    assert rx.counters[NAME].score == SCORE_MAX
    refused = 0
    while True:  # the right successors again: refused while the score is at the limit
        t += 0.01
        c = next_counter(c)
        res = _rx(rx, c, t)
        if isinstance(res, Decoded):
            break
        assert res.kind is FrameError.COUNTER_JUMPED
        assert res.detail == f"counter score {rx.counters[NAME].score}"
        refused += 1
    assert refused == SCORE_MAX - SCORE_LIMIT and rx.counters[NAME].score == SCORE_LIMIT - 1


@pytest.mark.parametrize(("score", "accepted"), [(SCORE_LIMIT, True), (SCORE_LIMIT + 1, False)])
def test_rx_threshold_is_exact(score: int, accepted: bool) -> None:
    rx = RxChecker(CODEC)
    assert isinstance(_rx(rx, 0, 0.0), Decoded)
    rx.counters[NAME].score = score
    assert isinstance(_rx(rx, 1, 0.01), Decoded) is accepted


def test_rx_timeout_resets_the_counter_exactly_after_the_timeout() -> None:
    rx = RxChecker(CODEC)
    assert isinstance(_rx(rx, 3, 0.0), Decoded)
    assert _kind(_rx(rx, 9, TIMEOUT)) is FrameError.COUNTER_JUMPED  # not yet
    assert isinstance(_rx(rx, 12, 2 * TIMEOUT + 1e-6), Decoded)  # accepted as the first


def test_rx_bad_crc_and_range_do_not_touch_the_counter_state() -> None:
    rx = RxChecker(CODEC)
    assert isinstance(_rx(rx, 3, 0.0), Decoded)
    bad = frame(NAME, counter=4)
    bad.data[0] ^= 0xFF
    assert _kind(rx.check(bad, 0.01)) is FrameError.BAD_CRC
    zeroed = frame(NAME, counter=4)
    zeroed.data[0] = 0
    if crc8(zeroed.arbitration_id, zeroed.data) != 0:
        assert _kind(rx.check(zeroed, 0.01)) is FrameError.BAD_CRC
    assert rx.counters[NAME].last == 3 and rx.counters[NAME].score == 0
    assert isinstance(_rx(rx, 4, 0.02), Decoded)


def test_rx_counter_15_is_out_of_range() -> None:
    rx = RxChecker(CODEC)
    msg = frame(NAME, counter=14)
    data = bytearray(msg.data)
    data[1] |= 0x0F
    msg.data = bytearray(resign(msg.arbitration_id, data))
    assert _kind(rx.check(msg, 0.0)) is FrameError.OUT_OF_RANGE
    assert rx.counters[NAME].last is None


def test_rx_counters_are_per_message() -> None:
    rx = RxChecker(CODEC)
    assert set(rx.counters) == {s.name for s in CODEC.table if s.protected}
    assert isinstance(_rx(rx, 3, 0.0), Decoded)
    inv = frame("INV_Feedback", counter=3)
    assert isinstance(rx.check(inv, 0.0), Decoded)  # its own first counter
    assert isinstance(_rx(rx, 4, 0.01), Decoded)


def test_rx_message_without_cycle_time_keeps_its_counter_supervision(tmp_path: Path) -> None:
    """No cycle time means no timeout: the counter history is never reset by a gap."""
    dbc = tmp_path / "event.dbc"
    dbc.write_text('VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 100 Event: 2 A\n'
                   ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" A\n'
                   ' SG_ AliveCounter : 8|4@1+ (1,0) [0|14] "" A\n')
    codec = Codec(dbc)
    assert codec.table.by_name["Event"].timeout_s == 0.0
    rx = RxChecker(codec)
    msg = codec.encode("Event", {}, counter=3)
    assert isinstance(rx.check(msg, 0.0), Decoded)
    assert _kind(rx.check(msg, 10.0)) is FrameError.COUNTER_REPEATED
