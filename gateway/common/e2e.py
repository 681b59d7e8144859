"""End-to-end frame protection: CRC-8 SAE J1850 and the 4-bit alive counter.

In the style of AUTOSAR E2E Profile 1: the CRC is CRC-8 SAE J1850 (polynomial 0x1D, initial
value 0xFF, final XOR 0xFF, check value 0x4B over "123456789", computed by `crccheck`)
over the DataID (here the 11-bit CAN identifier, low byte then high byte) followed by the
payload without the CRC byte (byte 0). The alive counter counts 0..14 and wraps; 15 is
never sent.

Receive-side counter handling follows openpilot's panda safety: a wrong-counter score rises
by one per unexpected counter (repeated or jumped) and falls by one per good one, clamped
to [0, SCORE_MAX]; the message is invalid while the score is at or above SCORE_LIMIT.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from crccheck.crc import Crc8SaeJ1850

COUNTER_MODULO = 15
SCORE_LIMIT = 5
SCORE_MAX = 10


def _table(poly: int) -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


# Byte-wise table of the same CRC: crccheck's bit loop costs ~14 us a frame, this ~1.5 us,
# which matters at six protected frames per 10 ms in lockstep. The tests check it against
# crccheck (`crc8_reference`) and the published check value.
_CRC_TABLE = _table(int(Crc8SaeJ1850._poly))
_CRC_INIT = int(Crc8SaeJ1850._initvalue)
_CRC_XOR = int(Crc8SaeJ1850._xor_output)


def crc8(frame_id: int, payload: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 over DataID (frame id, little endian) and payload bytes 1.. ."""
    table = _CRC_TABLE
    crc = table[_CRC_INIT ^ (frame_id & 0xFF)]
    crc = table[crc ^ ((frame_id >> 8) & 0xFF)]
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return crc ^ _CRC_XOR


def crc8_reference(frame_id: int, payload: bytes | bytearray) -> int:
    """The same CRC computed by `crccheck` (reference for the tests)."""
    data = bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(payload[1:])
    return int(Crc8SaeJ1850.calc(data))


def next_counter(counter: int) -> int:
    """The alive counter that follows `counter` (0..14, wrapping)."""
    return (counter + 1) % COUNTER_MODULO


class CounterVerdict(enum.Enum):
    """How a received alive counter relates to the previous one."""

    OK = "ok"
    FIRST = "first"
    REPEATED = "repeated"
    JUMPED = "jumped"
    INVALID = "invalid"


@dataclass
class CounterState:
    """Receive-side alive-counter supervision of one message."""

    last: int | None = None
    score: int = 0

    def update(self, counter: int) -> CounterVerdict:
        """Check `counter` against the last one, update the score, return the verdict."""
        if not 0 <= counter < COUNTER_MODULO:
            verdict = CounterVerdict.INVALID
        elif self.last is None:
            verdict = CounterVerdict.FIRST
        elif counter == self.last:
            verdict = CounterVerdict.REPEATED
        elif counter == next_counter(self.last):
            verdict = CounterVerdict.OK
        else:
            verdict = CounterVerdict.JUMPED
        if verdict in (CounterVerdict.OK, CounterVerdict.FIRST):
            self.score = max(self.score - 1, 0)
        else:
            self.score = min(self.score + 1, SCORE_MAX)
        if verdict is not CounterVerdict.INVALID:
            self.last = counter
        return verdict

    @property
    def valid(self) -> bool:
        """False while too many recent counters were wrong."""
        return self.score < SCORE_LIMIT

    def reset(self) -> None:
        """Forget the history (after a timeout the next counter is accepted as the first)."""
        self.last = None
