"""Smoke tests of the SocketCAN stack on a real vcan0: python-can, can-utils, link state.

All of this runs in the one pytest process (starting Python is slow in the test VM);
only the C tools (cansend, candump, ip) are started as separate processes.
"""

from __future__ import annotations

import errno
import re
import shutil
import subprocess
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

import can
import pytest

from gateway.rxqueue import DropWatch, enlarge, raw_socket

if TYPE_CHECKING:
    from conftest import CandumpLog

pytestmark = pytest.mark.vcan

RECV_TIMEOUT = 5.0


def _bus(channel: str, *ids: int, extended: bool = False) -> can.BusABC:
    """A socketcan bus that only receives the given ids (frames from other tests or the
    candump probe do not get in the way)."""
    mask = 0x1FFFFFFF if extended else 0x7FF
    filters = [{"can_id": i, "can_mask": mask, "extended": extended} for i in ids] or None
    return can.Bus(interface="socketcan", channel=channel, can_filters=filters)


def _need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.skip(f"{tool} not found (install can-utils / iproute2)")
    return path


@pytest.fixture
def bus_pair(vcan_channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    tx = can.Bus(interface="socketcan", channel=vcan_channel)
    rx = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def test_python_can_round_trip(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = bus_pair
    sent = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes.fromhex("DEADBEEF")),
        can.Message(arbitration_id=0x18FF50E5, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
    ]
    # Drop anything already queued (e.g. probe frames of another test's candump).
    while rx.recv(0) is not None:
        pass
    before = time.time()
    for msg in sent:
        tx.send(msg)
    got = []
    deadline = time.monotonic() + RECV_TIMEOUT
    while len(got) < len(sent) and time.monotonic() < deadline:
        msg = rx.recv(0.5)
        if msg is not None:
            got.append(msg)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent
    ]
    for m in got:
        assert m.channel == "vcan0"
        assert not m.is_error_frame and not m.is_remote_frame
        assert before - 1.0 <= m.timestamp <= time.time() + 1.0
    # socketcan does not hand a bus its own frames unless asked to.
    assert tx.recv(0.2) is None


def test_cansend_received_by_python_can(vcan_channel: str) -> None:
    cansend = _need("cansend")
    with _bus(vcan_channel, 0x123) as rx:
        subprocess.run([cansend, vcan_channel, "123#DEADBEEF"], check=True, timeout=30)
        msg = rx.recv(RECV_TIMEOUT)
    assert msg is not None, "python-can received nothing after cansend"
    assert msg.arbitration_id == 0x123
    assert not msg.is_extended_id
    assert msg.dlc == 4
    assert bytes(msg.data) == bytes.fromhex("DEADBEEF")


def test_a_full_receive_queue_counts_its_drops(vcan_channel: str) -> None:
    """The daemon's `rx_dropped`: a CAN socket that is not read keeps the oldest frames its
    queue holds and the kernel counts the rest."""
    sent = 400
    with _bus(vcan_channel, 0x5A5) as rx, can.Bus(interface="socketcan",
                                                   channel=vcan_channel) as tx:
        sock = raw_socket(rx)
        assert sock is not None
        enlarge(sock, 1)  # the kernel's minimum: a handful of frames
        watch = DropWatch(sock)
        assert watch.available
        for i in range(sent):
            msg = can.Message(arbitration_id=0x5A5, is_extended_id=False,
                              data=i.to_bytes(2, "big"))
            for _ in range(100):
                try:
                    tx.send(msg, timeout=1.0)
                    break
                except can.CanError:
                    time.sleep(0.01)  # the sender's own queue is full: let it drain
            else:
                pytest.fail(f"could not send frame {i}")
        time.sleep(0.2)
        new = watch.poll()
        got = []
        while (msg := rx.recv(0.2)) is not None:
            got.append(int.from_bytes(msg.data, "big"))
    assert new > 0 and got, (new, len(got))
    assert len(got) + new == sent
    assert got == list(range(len(got)))  # the newest frames are the ones dropped
    assert watch.poll() == 0


def test_python_can_frame_seen_by_candump(candump: CandumpLog, vcan_channel: str) -> None:
    with can.Bus(interface="socketcan", channel=vcan_channel) as tx:
        before = time.time()
        tx.send(
            can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes.fromhex("DEADBEEF"))
        )
        tx.send(
            can.Message(arbitration_id=0x18FF50E5, is_extended_id=True, data=bytes.fromhex("0102"))
        )
    std = candump.wait_for(rf"^\((\d+\.\d{{6}})\) {vcan_channel} 123#DEADBEEF$")
    ext = candump.wait_for(rf"^\((\d+\.\d{{6}})\) {vcan_channel} 18FF50E5#0102$")
    for m in (std, ext):
        assert before - 1.0 <= float(m[1]) <= time.time() + 1.0, m[0]
    frames = candump.frames()
    assert [(f.channel, f.can_id, f.data) for f in frames] == [
        (vcan_channel, "123", "DEADBEEF"),
        (vcan_channel, "18FF50E5", "0102"),
    ], candump.path.read_text()


def _ip_link(channel: str, state: str) -> None:
    ip = _need("ip")
    res = subprocess.run(
        [ip, "link", "set", channel, state], capture_output=True, text=True, timeout=30
    )
    if res.returncode != 0:
        if re.search(r"not permitted|permission denied", res.stderr, re.I):
            pytest.skip(f"`ip link set {channel} {state}` not permitted here: {res.stderr.strip()}")
        pytest.fail(f"`ip link set {channel} {state}` failed: {res.stderr.strip()}")


@pytest.fixture
def link_flap(vcan_channel: str) -> Iterator[str]:
    """The channel; brought back up at teardown whatever the test did to it."""
    try:
        yield vcan_channel
    finally:
        subprocess.run(["ip", "link", "set", vcan_channel, "up"], capture_output=True, timeout=30)


def test_link_down_send_raises_then_recovers(link_flap: str) -> None:
    channel = link_flap
    frame = can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x01\x02\x03")
    with can.Bus(interface="socketcan", channel=channel) as tx:
        tx.send(frame)  # sends while the link is up

        _ip_link(channel, "down")
        with pytest.raises(can.CanOperationError) as excinfo:
            tx.send(frame)
        assert excinfo.value.error_code == errno.ENETDOWN, excinfo.value

        _ip_link(channel, "up")
        with _bus(channel, 0x321) as rx:
            tx.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\xaa"))
            msg = rx.recv(RECV_TIMEOUT)
    assert msg is not None, "no frame received after the link came back up"
    assert (msg.arbitration_id, bytes(msg.data)) == (0x321, b"\xaa")
