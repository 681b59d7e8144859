"""sd_notify over the standard library: READY, WATCHDOG and STOPPING datagrams.

The protocol is a datagram to the socket named by systemd in `$NOTIFY_SOCKET` (a leading
'@' means the abstract namespace). Without that variable every call is a no-op, so the
daemon runs the same outside systemd. Errors are counted, never raised.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Send sd_notify messages; the watchdog interval comes from `$WATCHDOG_USEC`."""

    def __init__(self) -> None:
        addr = os.environ.get("NOTIFY_SOCKET", "")
        self.address: str | None = ("\0" + addr[1:] if addr.startswith("@") else addr) or None
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_s: float | None = int(usec) / 1e6 if usec.isdigit() else None
        self.errors = 0
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notify socket."""
        return self.address is not None

    def notify(self, state: str) -> bool:
        """Send `state` (e.g. "READY=1"); return whether it was sent."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)  # a full socket must never stall the loop
            self._sock.sendto(state.encode(), self.address)
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self) -> bool:
        """READY=1."""
        return self.notify("READY=1")

    def watchdog(self) -> bool:
        """WATCHDOG=1 (send every half of the watchdog interval)."""
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        """STOPPING=1."""
        return self.notify("STOPPING=1")

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
