"""Residual risk of the frame protection: how likely a random frame passes every check.

For each protected message: the CRC-8 passes 1 of the 256 values of byte 0; the alive
counter passes 1 of its 16 values once the receiver has seen a frame (only the next
counter; a first frame after a timeout passes 15 of 16); the range check passes the
fraction of each signal's raw values that decodes inside its DBC range. Their product is
the probability that a random 8-byte payload on that id is accepted. `derive()` computes
it from the DBC; `tests/safety/test_residual_risk.py` checks each factor against the real
receive checks (`RxChecker`) by enumeration, and the README's figures against `derive()`.

`python tests/safety/residual_risk.py` prints the README's table.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

_HERE = Path(__file__).resolve()
sys.path.insert(0, str(_HERE.parents[2]))

from gateway.common.codec import Codec  # noqa: E402
from gateway.common.e2e import COUNTER_MODULO  # noqa: E402
from gateway.common.messages import PROTECTION_SIGNALS  # noqa: E402

FLOOD_PER_S = 1000.0
CRC_VALUES = 256
COUNTER_VALUES = 16  # a 4-bit field
COUNTER_ACCEPTED = 1  # only the next counter (e2e.CounterState: OK)


@dataclass(frozen=True)
class Residual:
    """One protected message's pass probabilities."""

    name: str
    p_crc: float
    p_counter: float
    p_range: float

    @property
    def per_frame(self) -> float:
        """A random payload with the right length passes CRC, counter and ranges."""
        return self.p_crc * self.p_counter * self.p_range

    def per_hour(self, rate: float = FLOOD_PER_S) -> float:
        """Expected accepted frames in an hour of random frames at `rate` per second."""
        return self.per_frame * rate * 3600.0

    def mean_time_s(self, rate: float = FLOOD_PER_S) -> float:
        """Mean time to the first accepted frame of such a flood, s."""
        return 1.0 / (self.per_frame * rate)


def in_range_fraction(length: int, signed: bool, scale: float, offset: float,
                      lo: float, hi: float) -> float:
    """Share of a signal's raw values whose physical value lies in [lo, hi] (the codec's
    check, with its 1e-9 tolerance)."""
    n = 1 << length
    rmin = -(n >> 1) if signed else 0
    rmax = rmin + n - 1
    a = max(rmin, math.ceil((lo - 1e-9 - offset) / scale - 1e-12))
    b = min(rmax, math.floor((hi + 1e-9 - offset) / scale + 1e-12))
    return max(b - a + 1, 0) / (1 << length)


def derive(codec: Codec | None = None) -> list[Residual]:
    """The pass probabilities of every protected message, from the DBC."""
    codec = codec or Codec()
    out = []
    for spec in codec.table:
        if not spec.protected:
            continue
        p_range = 1.0
        for sig in codec.db.get_message_by_name(spec.name).signals:
            if sig.name in PROTECTION_SIGNALS:
                continue
            lo = -math.inf if sig.minimum is None else float(sig.minimum)
            hi = math.inf if sig.maximum is None else float(sig.maximum)
            p_range *= in_range_fraction(sig.length, sig.is_signed, float(sig.scale),
                                         float(sig.offset), lo, hi)
        out.append(Residual(spec.name, 1.0 / CRC_VALUES, COUNTER_ACCEPTED / COUNTER_VALUES,
                            p_range))
    return out


def table(rows: list[Residual]) -> str:
    """The README's table."""
    lines = ["| message | CRC | counter | ranges | per frame | per hour at 1000 frames/s "
             "| mean time to the first |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r.name} | 1/{CRC_VALUES} | {COUNTER_ACCEPTED}/{COUNTER_VALUES} | "
                     f"{r.p_range:.4f} | {r.per_frame:.3g} | {r.per_hour():.0f} | "
                     f"{r.mean_time_s():.0f} s |")
    return "\n".join(lines)


if __name__ == "__main__":
    assert COUNTER_MODULO == 15
    print(table(derive()))
