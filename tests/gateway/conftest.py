"""Fixtures shared by the gateway tests."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest


@pytest.fixture
def udp_pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    """A receiving and a connected sending UDP socket on loopback: a real kernel socket
    for the receive-queue options (size, drop count), which are the socket layer's."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx.connect(rx.getsockname())
    yield rx, tx
    rx.close()
    tx.close()
