"""The receive-queue helpers on a real kernel socket (UDP on loopback: the size and drop
count options are the socket layer's, the same for a raw CAN socket)."""

from __future__ import annotations

import socket

import can
import pytest

from gateway.rxqueue import DropWatch, dropped, enlarge, queue_wait, raw_socket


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
