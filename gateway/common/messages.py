"""The message table: every frame on the bus, derived from the DBC and nothing else.

One row per DBC message: id, name, period (GenMsgCycleTime), timeout (a few periods),
length, whether it carries the E2E protection (AliveCounter + CRC), and its senders. The
table drives the receive freshness checks and the transmit schedule; there is no second
list of ids anywhere.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cantools.database

TIMEOUT_PERIODS = 3.0
PROTECTION_SIGNALS = frozenset({"AliveCounter", "CRC"})


@dataclass(frozen=True)
class MessageSpec:
    """One row of the message table."""

    frame_id: int
    name: str
    period_s: float
    timeout_s: float
    dlc: int
    protected: bool
    senders: tuple[str, ...]
    signals: tuple[str, ...]


class MessageTable:
    """Lookup of message specs by id and by name, built from a cantools database."""

    def __init__(self, db: cantools.database.can.Database,
                 timeout_periods: float = TIMEOUT_PERIODS) -> None:
        specs = []
        for m in db.messages:
            period = (m.cycle_time or 0) / 1000.0
            names = tuple(s.name for s in m.signals)
            specs.append(MessageSpec(
                frame_id=m.frame_id, name=m.name, period_s=period,
                timeout_s=round(period * timeout_periods, 9), dlc=m.length,
                protected=set(names) >= PROTECTION_SIGNALS,
                senders=tuple(m.senders), signals=names))
        self.by_id: dict[int, MessageSpec] = {s.frame_id: s for s in specs}
        self.by_name: dict[str, MessageSpec] = {s.name: s for s in specs}

    def __iter__(self) -> Iterator[MessageSpec]:
        return iter(sorted(self.by_id.values(), key=lambda s: s.frame_id))

    def __len__(self) -> int:
        return len(self.by_id)

    def sent_by(self, node: str) -> tuple[MessageSpec, ...]:
        """The messages `node` transmits, in id order."""
        return tuple(s for s in self if node in s.senders)

    def received_by(self, node: str) -> tuple[MessageSpec, ...]:
        """The messages `node` does not send itself (it checks them on receive)."""
        return tuple(s for s in self if node not in s.senders)
