"""Latest-value store and receive listener: freshness, bad-frame flags, never raising."""

from __future__ import annotations

import logging
import threading

import can
import pytest
from safety_support import CODEC, frame, raw_frame

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.store import LatestValueStore, RxListener, Sample

WS = "WheelSpeeds"
TIMEOUT = CODEC.table.by_name[WS].timeout_s


def _store() -> LatestValueStore:
    return LatestValueStore(RxChecker(CODEC))


def test_good_frame_is_stored_with_its_receive_time() -> None:
    store = _store()
    assert store.get(WS) is None and store.seq(WS) == 0 and not store.fresh(WS, 0.0)
    res = store.put(frame(WS, timestamp=9.0), 1.0)
    assert isinstance(res, Decoded) and res.timestamp == 1.0
    sample = store.get(WS)
    assert sample == Sample(res, 1.0, 1.0) and store.seq(WS) == 1
    store.put(frame(WS), 1.01)
    assert store.seq(WS) == 2 and store.get(WS) == Sample(store.get(WS).decoded, 1.01, 1.01)  # type: ignore[union-attr]
    assert store.take_bad() == {}


def test_freshness_boundary_is_the_table_timeout() -> None:
    store = _store()
    store.put(frame(WS), 0.0)
    assert store.fresh(WS, 0.0) and store.fresh(WS, TIMEOUT)
    assert not store.fresh(WS, TIMEOUT + 1e-9)
    assert not store.fresh("SuspensionTravel", 0.0)
    store.put(frame(WS), 10.0)  # the age counts, not the time
    assert store.fresh(WS, 10.0 + TIMEOUT) and not store.fresh(WS, 10.0 + 2 * TIMEOUT)


def test_a_frame_that_waited_in_the_queue_is_as_old_as_its_arrival() -> None:
    store = _store()
    res = store.put(frame(WS), 1.0, waited=2 * TIMEOUT)  # read late behind a backlog
    assert isinstance(res, Decoded) and res.timestamp == 1.0 - 2 * TIMEOUT
    assert store.get(WS) == Sample(res, 1.0 - 2 * TIMEOUT, 1.0)
    assert not store.fresh(WS, 1.0)  # stale when read: no control on it
    store.put(frame(WS), 1.01, waited=0.5 * TIMEOUT)
    assert store.fresh(WS, 1.01) and not store.fresh(WS, 1.01 + 0.6 * TIMEOUT)


def test_bad_frame_flags_the_message_until_taken_and_keeps_the_last_good_value() -> None:
    store = _store()
    good = frame(WS)
    store.put(good, 0.0)
    res = store.put(raw_frame(good.arbitration_id, bytes(good.data[:4])), 0.005)
    assert isinstance(res, BadFrame) and res.kind is FrameError.WRONG_DLC
    assert store.get(WS) is not None and store.get(WS).rx_time == 0.0  # type: ignore[union-attr]
    assert store.seq(WS) == 1
    store.put(frame(WS), 0.01)  # a good frame later does not clear the flag
    assert store.take_bad() == {WS: FrameError.WRONG_DLC}
    assert store.take_bad() == {}


def test_last_bad_kind_wins_and_unnamed_bad_frames_flag_nothing() -> None:
    store = _store()
    tq = frame("VCU_TorqueRequest", counter=2)
    store.put(tq, 0.0)
    store.put(tq, 0.01)  # replay
    bad = frame("VCU_TorqueRequest", counter=3)
    bad.data[0] ^= 1
    store.put(bad, 0.02)
    store.put(raw_frame(0x7FF, bytes(8)), 0.02)
    store.put(raw_frame(0x100, bytes(8), error=True), 0.02)
    assert store.take_bad() == {"VCU_TorqueRequest": FrameError.BAD_CRC}


def test_concurrent_puts_lose_nothing() -> None:
    store = _store()
    msgs = [frame(WS) for _ in range(200)]

    def feed() -> None:
        for m in msgs:
            store.put(m, 0.0)

    threads = [threading.Thread(target=feed) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert store.seq(WS) == 800 and store.checker.stats.good == 800


def test_listener_stores_and_taps() -> None:
    store, tapped = _store(), list[can.Message]()
    listener = RxListener(store, lambda: 4.0, tapped.append)
    msg = frame(WS)
    listener.on_message_received(msg)
    assert tapped == [msg] and store.get(WS).rx_time == 4.0  # type: ignore[union-attr]
    RxListener(store, lambda: 5.0).on_message_received(msg)  # no tap
    assert store.get(WS).rx_time == 5.0  # type: ignore[union-attr]
    RxListener(store, lambda: 6.0, waited=lambda m: 0.25).on_message_received(msg)
    assert store.get(WS) == Sample(store.get(WS).decoded, 5.75, 6.0)  # type: ignore[union-attr]
    assert listener.errors == 0


def test_listener_reports_each_stored_frame() -> None:
    """`good` sees the frames stored (the loop's wake), with the time they were read, and
    not a bad one."""
    store, seen = _store(), list[tuple[str, float]]()
    listener = RxListener(store, lambda: 7.0, good=lambda dec, now: seen.append((dec.name, now)))
    listener.on_message_received(frame(WS))
    bad = frame(WS)
    bad.dlc = 3
    bad.data = bad.data[:3]
    listener.on_message_received(bad)
    assert seen == [(WS, 7.0)] and store.checker.stats.bad_total == 1


def test_listener_survives_errors(monkeypatch: pytest.MonkeyPatch,
                                  caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="quadgw.rx")
    store = _store()

    def bad_tap(msg: can.Message) -> None:
        raise OSError("disk full")

    listener = RxListener(store, lambda: 0.0, bad_tap)
    listener.on_message_received(frame(WS))
    listener.on_message_received(frame(WS))  # within the log interval: counted, not logged
    assert listener.errors == 2
    slept: list[float] = []
    monkeypatch.setattr("gateway.store.time.sleep", slept.append)
    listener.on_error(can.CanOperationError("link down"))
    assert listener.errors == 3
    assert slept and 0.0 < slept[0] <= 0.05
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("quadgw.rx", logging.WARNING, 'receive error error="disk full" count=1'),
        ("quadgw.rx", logging.WARNING, 'bus receive error error="link down" count=3')]


def test_stale_is_fresh_for_many_at_once() -> None:
    """`stale(names, now)` lists exactly the names `fresh` refuses, at the boundary too."""
    store = _store()
    names = [WS, "SuspensionTravel", "VCU_TorqueRequest"]
    assert store.stale(names, 0.0) == names  # nothing received yet
    store.put(frame(WS), 0.0)
    store.put(frame("SuspensionTravel"), 0.004)
    for now in (0.0, TIMEOUT, TIMEOUT + 1e-9, 0.004 + TIMEOUT, 0.004 + TIMEOUT + 1e-9, 1.0):
        assert store.stale(names, now) == [n for n in names if not store.fresh(n, now)]
    assert store.stale(names, TIMEOUT) == ["VCU_TorqueRequest"]
    assert store.stale(names, TIMEOUT + 1e-9) == [WS, "VCU_TorqueRequest"]
    assert store.stale([], 0.0) == []
