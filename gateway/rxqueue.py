"""The kernel's receive queue of a SocketCAN socket: its size, and the frames it dropped.

The daemon reads a raw CAN socket in its loop thread between cycles (`InlineReceiver`) or
in python-can's Notifier thread. When reading falls behind (a flood of foreign frames, a
slow machine, a long solve holding the interpreter), frames wait in the socket's kernel
queue; once the queue is full the kernel drops the newest ones
and counts them. The daemon asks for a larger queue at start-up and reads that count, so a
frame lost before the gateway could check it is counted and logged, not silent.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import can

# Linux socket options (asm-generic/socket.h); the socket module may lack the names.
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)
_MEMINFO_FIELDS = 9  # SK_MEMINFO_VARS; the last one, SK_MEMINFO_DROPS, is the drop count
# A longer wait than this (scaled s: wall s / loop.time_scale) is not a queue (a 2 MiB queue
# holds under a second of a full 1 Mbit/s bus) but a frame stamped on another clock, or a
# wall-clock step: taken as 0. Scaled, so that a slow host on a stretched time scale (a
# test VM) stores a frame that waited long at its kernel time, as the car would.
MAX_PLAUSIBLE_WAIT_S = 10.0


def raw_socket(bus: Any) -> socket.socket | None:
    """The kernel socket behind a python-can SocketCAN bus (None for other interfaces)."""
    sock = getattr(bus, "socket", None)
    return sock if isinstance(sock, socket.socket) else None


def queue_wait(msg: can.Message, scale: float = 1.0,
               wall: float | None = None) -> float:
    """How long `msg` waited between its receive timestamp (the kernel's, on SocketCAN; the
    sender's, on python-can's virtual bus) and now, in scaled s; 0 when not plausible."""
    waited = (time.time() if wall is None else wall) - msg.timestamp
    if msg.timestamp <= 0 or not 0.0 < waited <= MAX_PLAUSIBLE_WAIT_S * scale:
        return 0.0
    return waited / scale


def enlarge(sock: socket.socket, want_bytes: int) -> int:
    """Ask for a receive queue of `want_bytes`; return the size the kernel granted.

    SO_RCVBUFFORCE passes `net.core.rmem_max` and needs CAP_NET_ADMIN; without it the
    request falls back to SO_RCVBUF, which the kernel caps at `net.core.rmem_max`. The
    kernel reports twice the requested size (it counts its bookkeeping in)."""
    for option in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, want_bytes)
            break
        except OSError:
            continue
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


def dropped(sock: socket.socket) -> int | None:
    """Frames the kernel dropped from the socket's full receive queue so far (None when
    the kernel does not report it)."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * _MEMINFO_FIELDS)
    except OSError:
        return None
    if len(raw) < 4 * _MEMINFO_FIELDS:
        return None
    return int(struct.unpack_from(f"{_MEMINFO_FIELDS}I", raw)[_MEMINFO_FIELDS - 1])


class DropWatch:
    """Follows the drop count of one socket; `poll()` returns the frames newly dropped."""

    def __init__(self, sock: socket.socket | None) -> None:
        self.sock = sock
        first = dropped(sock) if sock is not None else None
        self.available = first is not None
        self._base = first or 0
        self.total = 0

    def poll(self) -> int:
        """Frames dropped since the previous call (0 when unknown)."""
        if self.sock is None or not self.available:
            return 0
        now = dropped(self.sock)
        if now is None:
            return 0
        new = max(0, now - self._base - self.total)
        self.total += new
        return new


class RxErrors(Protocol):
    """What `InlineReceiver` feeds: a listener that also counts receive errors."""

    def on_message_received(self, msg: can.Message) -> None: ...

    def bus_error(self, exc: Exception) -> None: ...


class InlineReceiver:
    """Reads the bus in the loop's own thread while the loop waits (`loop.receive: inline`).

    With python-can's Notifier a frame passes two threads: the receive thread stores it
    and wakes the loop, which then has to take the interpreter lock from it. Here the loop
    blocks in the bus's `recv` itself until its next deadline or its input frame: a frame
    is stored as it arrives and the cycle starts in the same thread, with no hand-over.
    Frames that arrive during a cycle wait in the kernel's queue, stamped on arrival (their
    age is counted: `queue_wait`), and are read before the next wait ends. `idle` is the
    `RateKeeper.wait` hook.
    """

    # Frames read at once after the input frame, at most (and only until the wait's end):
    # what came with it (six frames a period here) is in the cycle, and a flood cannot
    # hold the cycle back.
    DRAIN_MAX = 32
    ERROR_PAUSE_S = 0.01  # after a receive error: a bus that keeps raising is not spun on

    def __init__(self, bus: can.BusABC, listener: RxErrors,
                 remaining: Callable[[float], float]) -> None:
        self.bus, self.listener, self.remaining = bus, listener, remaining

    def idle(self, t: float, event: threading.Event | None) -> None:
        """Store frames until scaled time `t` (`remaining(t)`: wall seconds left) or until
        `event` is set; then the frames already queued, up to `DRAIN_MAX` and while `t`
        has not passed."""
        while event is None or not event.is_set():
            left = self.remaining(t)
            if left <= 0.0:
                return
            self._read(left)
        for _ in range(self.DRAIN_MAX):
            if self.remaining(t) <= 0.0 or not self._read(0.0):
                break

    def _read(self, timeout: float) -> bool:
        """One frame (waiting at most `timeout` wall s) into the listener; False if none."""
        try:
            msg = self.bus.recv(timeout)
        except (can.CanError, OSError, ValueError) as exc:
            self.listener.bus_error(exc)
            time.sleep(min(max(timeout, 0.0), self.ERROR_PAUSE_S))
            return False
        if msg is None:
            return False
        self.listener.on_message_received(msg)
        return True
