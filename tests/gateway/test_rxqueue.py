"""The receive-queue helpers on a real kernel socket (UDP on loopback: the size and drop
count options are the socket layer's, the same for a raw CAN socket), and the loop's own
reading of the bus (`InlineReceiver`) on a scripted bus and on python-can's virtual one."""

from __future__ import annotations

import socket
import threading
import time
from typing import cast

import can
import pytest

from gateway.rxqueue import (
    DropWatch,
    InlineReceiver,
    dropped,
    enlarge,
    queue_wait,
    raw_socket,
)


def test_enlarge_reports_what_the_kernel_granted(udp_pair: tuple[socket.socket, ...]) -> None:
    rx, _ = udp_pair
    small = enlarge(rx, 4096)
    assert small == rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert small >= 4096  # the kernel counts its bookkeeping in (twice the ask)
    assert enlarge(rx, 65536) > small


def test_frames_dropped_from_a_full_queue_are_counted(udp_pair: tuple[socket.socket, ...]) -> None:
    rx, tx = udp_pair
    enlarge(rx, 2048)
    watch = DropWatch(rx)
    assert watch.available and watch.poll() == 0
    sent = 300
    for i in range(sent):
        tx.send(i.to_bytes(2, "big") * 50)
    new = watch.poll()
    rx.setblocking(False)
    got = []
    while True:
        try:
            got.append(int.from_bytes(rx.recv(200)[:2], "big"))
        except BlockingIOError:
            break
    assert new > 0 and got  # the queue held some and the kernel dropped the rest
    assert len(got) + new == sent
    assert got == list(range(len(got)))  # the newest datagrams are the ones dropped
    assert watch.poll() == 0 and watch.total == new == dropped(rx)


def test_a_socket_that_cannot_report_is_not_watched() -> None:
    class NoSocket:
        pass

    assert raw_socket(NoSocket()) is None
    watch = DropWatch(None)
    assert not watch.available and watch.poll() == 0 and watch.total == 0


@pytest.mark.parametrize(("stamp", "scale", "wait"), [
    (999.8, 1.0, 0.2), (999.8, 10.0, 0.02),  # waited 0.2 s (wall), in the loop's clock
    (1000.5, 1.0, 0.0),  # stamped after now: a wall-clock step, taken as no wait
    (0.0, 1.0, 0.0),  # no timestamp
    (900.0, 1.0, 0.0),  # 100 s is no queue: another clock or a step, taken as no wait
    (900.0, 20.0, 5.0),  # ... but on a time scale of 20 it is 5 scaled s: a long queue
    (500.0, 20.0, 0.0),  # 25 scaled s is not
])
def test_queue_wait_from_the_receive_timestamp(stamp: float, scale: float, wait: float) -> None:
    msg = can.Message(arbitration_id=0x200, data=bytes(8), timestamp=stamp)
    assert queue_wait(msg, scale, wall=1000.0) == pytest.approx(wait)


class _ScriptBus:
    """A bus whose `recv` returns scripted frames (or raises) and moves a fake clock: each
    `(at, item)` is delivered when the wait reaches scaled time `at`."""

    def __init__(self, script: list[tuple[float, object]], cost: float = 0.0) -> None:
        self.script = list(script)
        self.t = 0.0
        self.cost = cost  # time each frame delivered takes (a slow host, a busy interpreter)
        self.timeouts: list[float] = []

    def remaining(self, t: float) -> float:
        return t - self.t

    def recv(self, timeout: float) -> can.Message | None:
        self.timeouts.append(timeout)
        if self.script and self.script[0][0] <= self.t + timeout:
            at, item = self.script.pop(0)
            self.t = max(self.t, at) + self.cost
            if isinstance(item, Exception):
                raise item
            assert isinstance(item, can.Message)
            return item
        self.t += timeout
        return None


class _Listener:
    def __init__(self, wake: threading.Event | None = None, wake_id: int = -1) -> None:
        self.got: list[tuple[float, int]] = []
        self.errors: list[Exception] = []
        self.wake, self.wake_id = wake, wake_id
        self.bus: _ScriptBus | None = None

    def on_message_received(self, msg: can.Message) -> None:
        assert self.bus is not None
        self.got.append((self.bus.t, msg.arbitration_id))
        if self.wake is not None and msg.arbitration_id == self.wake_id:
            self.wake.set()

    def bus_error(self, exc: Exception) -> None:
        self.errors.append(exc)


def _msg(frame_id: int) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False)


def _receiver(script: list[tuple[float, object]], wake: threading.Event | None = None,
              wake_id: int = -1, cost: float = 0.0
              ) -> tuple[InlineReceiver, _ScriptBus, _Listener]:
    bus, listener = _ScriptBus(script, cost), _Listener(wake, wake_id)
    listener.bus = bus
    return InlineReceiver(cast(can.BusABC, bus), listener, bus.remaining), bus, listener


def test_inline_receiver_stores_frames_until_the_time() -> None:
    rx, bus, listener = _receiver([(0.001, _msg(1)), (0.004, _msg(2)), (0.012, _msg(3))])
    rx.idle(0.010, None)
    assert listener.got == [(0.001, 1), (0.004, 2)]  # the third comes after the wait
    assert bus.t == pytest.approx(0.010)
    rx.idle(0.020, None)
    assert listener.got[-1] == (0.012, 3)


def test_inline_receiver_returns_on_the_input_frame_with_what_came_with_it() -> None:
    wake = threading.Event()
    rx, bus, listener = _receiver([(0.002, _msg(7)), (0.003, _msg(9)), (0.003, _msg(10)),
                                   (0.005, _msg(11))], wake, wake_id=9)
    rx.idle(0.010, wake)
    # 9 sets the wake; 10 was already queued (read without waiting); 11 is left
    assert listener.got == [(0.002, 7), (0.003, 9), (0.003, 10)]
    assert bus.t == pytest.approx(0.003) and bus.timeouts[-1] == 0.0


def test_inline_receiver_drain_is_bounded() -> None:
    wake = threading.Event()
    flood = [(0.001, _msg(9))] + [(0.001, _msg(5))] * (3 * InlineReceiver.DRAIN_MAX)
    rx, _, listener = _receiver(flood, wake, wake_id=9)
    rx.idle(0.010, wake)
    assert len(listener.got) == 1 + InlineReceiver.DRAIN_MAX  # the cycle is not held back


def test_inline_receiver_drain_ends_with_the_wait() -> None:
    """Frames that each take 1 ms to read (a flood on a slow host): the reading after the
    input frame stops at the wait's end, not at the frame count."""
    wake = threading.Event()
    flood = [(0.001, _msg(9))] + [(0.001, _msg(5))] * (3 * InlineReceiver.DRAIN_MAX)
    rx, bus, listener = _receiver(flood, wake, wake_id=9, cost=0.001)
    rx.idle(0.010, wake)
    assert bus.t == pytest.approx(0.010) and len(listener.got) == 9


def test_inline_receiver_counts_errors_and_goes_on(monkeypatch: pytest.MonkeyPatch) -> None:
    pauses: list[float] = []
    monkeypatch.setattr("gateway.rxqueue.time.sleep", pauses.append)
    rx, _, listener = _receiver([(0.001, can.CanOperationError("link down")),
                                 (0.002, _msg(4))])
    rx.idle(0.010, None)
    assert [str(e) for e in listener.errors] == ["link down"]
    assert listener.got == [(0.002, 4)]
    assert pauses and 0.0 < pauses[0] <= InlineReceiver.ERROR_PAUSE_S


def test_inline_receiver_on_a_virtual_bus() -> None:
    channel = f"quadgw-test-inline-{time.monotonic_ns()}"
    tx, bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual",
                                                                     channel=channel)
    try:
        got: list[int] = []
        wake = threading.Event()

        class Store:
            def on_message_received(self, msg: can.Message) -> None:
                got.append(msg.arbitration_id)
                if msg.arbitration_id == 0x200:
                    wake.set()

            def bus_error(self, exc: Exception) -> None:  # pragma: no cover - not raised
                raise AssertionError(exc)

        end = time.monotonic() + 5.0
        rx = InlineReceiver(bus, Store(), lambda t: t - time.monotonic())
        for frame_id in (0x100, 0x200, 0x210):
            tx.send(_msg(frame_id))
        rx.idle(end, wake)
        assert got == [0x100, 0x200, 0x210] and time.monotonic() < end
    finally:
        tx.shutdown()
        bus.shutdown()
