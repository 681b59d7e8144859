"""A thin layer over cantools: encode and decode by name, with the E2E and range checks.

The frames whose signals are all integers of one byte order (every frame of the DBC: the
GPS logger's are big-endian, the others little-endian) are packed and unpacked by
`Layout`, precompiled from the DBC's layout at start-up: one integer, shifts and masks,
cantools' own rounding; anything it does not take (a missing
signal, a value out of range) goes through cantools, which raises as it always did.
`Codec` is stateless apart from its transmit alive counters; `RxChecker` adds the
receive-side counter supervision and the per-class bad-frame counts. Bad frames are
classified (`FrameError`) and returned, never raised: the control loop only ever sees a
`Decoded` value or a `BadFrame` record.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple, cast

import can
import cantools.database

from dbc import DBC_PATH
from gateway.common.e2e import CounterState, CounterVerdict, crc8, next_counter
from gateway.common.log import RateLimitedLog
from gateway.common.messages import MessageSpec, MessageTable

_LOG = logging.getLogger("quadgw.codec")


class CodecError(ValueError):
    """A programming error on the transmit side: unknown message or signal, value out of range."""


class FrameError(enum.Enum):
    """Classes of bad received frames."""

    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    COUNTER_REPEATED = "counter_repeated"
    COUNTER_JUMPED = "counter_jumped"
    OUT_OF_RANGE = "out_of_range"
    NOT_DATA = "not_data"
    IMPLAUSIBLE = "implausible"
    # not a bad frame: a first frame after its input went stale, held until the next agrees
    UNCONFIRMED = "unconfirmed"


# what a plausibility check returns for a frame it holds (`gateway.plausibility`)
UNCONFIRMED_DETAIL = "unconfirmed: held until the next frame agrees"


class Decoded(NamedTuple):
    """A frame that passed every check: physical signal values by name (a named tuple:
    immutable, and built for every frame received at half a frozen dataclass's cost)."""

    name: str
    values: Mapping[str, float]
    timestamp: float


@dataclass(frozen=True)
class BadFrame:
    """A frame that failed a check, with the class and a short detail."""

    kind: FrameError
    frame_id: int
    name: str | None
    detail: str
    timestamp: float


# decoding: name, shift, mask, sign bit, scale, offset, and the receive range check's
# limits (the DBC's [minimum, maximum], 1e-9 either side)
_Dec = tuple[str, int, int, int, float, float, float, float]
# encoding: name, the transmit range (cantools' own tolerance), offset, scale, mask, shift
_Enc = tuple[str, float, float, float, float, int, int]


_E2E_SIGNALS = frozenset(("AliveCounter", "CRC"))


def _shift(sig: cantools.database.can.Signal, length: int) -> int:
    """The signal's least significant bit in the payload read as one integer in the
    signal's byte order (a big-endian signal's DBC start bit is its most significant)."""
    if sig.byte_order == "little_endian":
        return int(sig.start)
    byte, bit = divmod(int(sig.start), 8)
    return (length - 1 - byte) * 8 + bit - (sig.length - 1)


class Layout:
    """Pack / unpack of one message of integer signals of one byte order, from the DBC
    layout."""

    def __init__(self, msg_def: cantools.database.can.Message) -> None:
        self.length = msg_def.length
        self.order: Literal["little", "big"] = (
            "big" if msg_def.signals and msg_def.signals[0].byte_order == "big_endian"
            else "little")
        self.names = frozenset(s.name for s in msg_def.signals)
        self.dec: list[_Dec] = []
        self.enc: list[_Enc] = []
        self.sat: list[_Enc] = []  # as enc, with the DBC range itself
        for sig in msg_def.signals:
            conv = sig.conversion
            scale, offset = float(conv.scale), float(conv.offset)
            mask = (1 << sig.length) - 1
            sign = 1 << (sig.length - 1) if sig.is_signed else 0
            shift = _shift(sig, self.length)
            self.dec.append((sig.name, shift, mask, sign, scale, offset,
                             -math.inf if sig.minimum is None else sig.minimum - 1e-9,
                             math.inf if sig.maximum is None else sig.maximum + 1e-9))
            tol = abs(scale) * 1e-6  # cantools' own range tolerance on encode
            self.enc.append((sig.name, cast(float, sig.minimum) - tol,
                             cast(float, sig.maximum) + tol, offset, scale, mask, shift))
            self.sat.append((sig.name, -math.inf if sig.minimum is None else sig.minimum,
                             math.inf if sig.maximum is None else sig.maximum, offset,
                             scale, mask, shift))
        self.n_values = len(self.names - _E2E_SIGNALS)

    def encode_saturated(self, values: Mapping[str, float], counter: int
                         ) -> bytearray | None:
        """The payload of `values` each held to its DBC range (a sensor's saturated
        output: [minimum, maximum], then packed as `encode` packs), with `counter` as
        AliveCounter and CRC 0 where the message has them; None when `values` is not
        exactly the other signals or a value is not a number."""
        if len(values) != self.n_values:
            return None
        word = 0
        try:
            for name, lo, hi, offset, scale, mask, shift in self.sat:
                v = (values[name] if name not in _E2E_SIGNALS
                     else counter if name == "AliveCounter" else 0)
                if not lo <= v <= hi:
                    v = min(max(v, lo), hi)
                    if not lo <= v <= hi:  # not a number
                        return None
                word |= (round((v - offset) / scale) & mask) << shift
        except KeyError:
            return None
        return bytearray(word.to_bytes(self.length, self.order))

    @staticmethod
    def fits(msg_def: cantools.database.can.Message) -> bool:
        """True when every signal is an integer of the message's one byte order whose
        whole range fits its bits (so a value that passes the range check always packs)."""
        orders = {sig.byte_order for sig in msg_def.signals}
        if len(orders) > 1:
            return False
        for sig in msg_def.signals:
            if sig.is_float or sig.minimum is None or sig.maximum is None:
                return False
            lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
            hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
            conv = sig.conversion
            raws = (conv.numeric_scaled_to_raw(sig.minimum),
                    conv.numeric_scaled_to_raw(sig.maximum))
            if not all(lo <= r <= hi for r in raws):
                return False
        return True

    def decode(self, data: bytes) -> dict[str, float]:
        """Physical values by signal name (raw * scale + offset, as cantools computes it)."""
        return self.decode_checked(data)[0]

    def decode_checked(self, data: bytes) -> tuple[dict[str, float], str | None]:
        """`decode` with the range check in the same pass: the values, and the name of the
        first signal outside its DBC range (None when all are inside)."""
        word = int.from_bytes(data, self.order)
        out = {}
        bad = None
        for name, shift, mask, sign, scale, offset, lo, hi in self.dec:
            raw = (word >> shift) & mask
            if raw & sign:
                raw -= mask + 1
            out[name] = v = float(raw * scale + offset)
            if bad is None and not lo <= v <= hi:
                bad = name
        return out, bad

    def encode(self, values: Mapping[str, float]) -> bytearray | None:
        """The payload, or None when `values` is not exactly the signals, all in range.

        The raw value is round((value - offset) / scale), what cantools' conversions
        compute for integer signals (the identity's and the integer-scaled one's are the
        same number in floats)."""
        if values.keys() != self.names:
            return None
        word = 0
        for name, lo, hi, offset, scale, mask, shift in self.enc:
            v = values[name]
            if not lo <= v <= hi:
                return None
            word |= (round((v - offset) / scale) & mask) << shift
        return bytearray(word.to_bytes(self.length, self.order))


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int, size: int) -> cantools.database.can.Database:
    """The parsed DBC at `path` as it is now (the key's stamp), parsed once per process:
    the codecs of a study's or a test's many lockstep runs share it (read-only)."""
    return cast(cantools.database.can.Database, cantools.database.load_file(path, strict=True))


def load_dbc(dbc_path: str | Path | None = None) -> cantools.database.can.Database:
    """The DBC (the project's own by default), parsed once for each version of its file."""
    path = Path(dbc_path or DBC_PATH).resolve()
    st = path.stat()
    return _load(str(path), st.st_mtime_ns, st.st_size)


class Codec:
    """Encode and decode the prototype's frames by message name, from the one DBC."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        self.db = load_dbc(dbc_path)
        self.table = MessageTable(self.db)
        self._defs = {m.name: m for m in self.db.messages}
        self._fast = {m.name: Layout(m) for m in self.db.messages if Layout.fits(m)}
        self._ranges = {m.name: [(s.name, -math.inf if s.minimum is None else s.minimum,
                                  math.inf if s.maximum is None else s.maximum)
                                 for s in m.signals] for m in self.db.messages}
        self._range_of = {m: {n: (lo, hi) for n, lo, hi in r} for m, r in self._ranges.items()}
        # per standard frame id: the table row and the precompiled layout, one lookup
        self._rx = {s.frame_id: (s, self._fast.get(s.name)) for s in self.table}
        self._tx_counter: dict[str, int] = {}

    def carried(self, name: str, signal: str, value: float) -> float:
        """`value` as a frame of message `name` carries it in `signal`: the DBC's raw
        integer round((value - offset) / scale), read back as raw * scale + offset (what a
        receiver decodes; the range is not checked here)."""
        try:
            conv = self._defs[name].get_signal_by_name(signal).conversion
        except KeyError:
            raise CodecError(f"unknown signal {name}.{signal}") from None
        scale, offset = float(conv.scale), float(conv.offset)
        return float(round((value - offset) / scale) * scale + offset)

    def encode(self, name: str, values: Mapping[str, float], timestamp: float = 0.0,
               counter: int | None = None) -> can.Message:
        """Build the frame of message `name`; protected messages get counter and CRC."""
        spec = self.table.by_name.get(name)
        if spec is None:
            raise CodecError(f"unknown message {name!r}")
        msg_def = self._defs[name]
        data = dict(values)
        if spec.protected:
            if counter is None:
                counter = self._tx_counter.get(name, -1)
                counter = next_counter(counter) if counter >= 0 else 0
                self._tx_counter[name] = counter
            data["AliveCounter"] = counter
            data["CRC"] = 0
        fast = self._fast.get(name)
        payload = fast.encode(data) if fast is not None else None
        if payload is None:
            try:
                payload = bytearray(msg_def.encode(data, strict=True))
            except (cantools.database.EncodeError, KeyError, ValueError) as exc:
                raise CodecError(f"{name}: {exc}") from exc
        if spec.protected:
            payload[0] = crc8(spec.frame_id, payload)
        return can.Message(arbitration_id=spec.frame_id, data=payload, is_extended_id=False,
                           timestamp=timestamp, dlc=spec.dlc)

    def encode_saturated(self, name: str, values: Mapping[str, float], timestamp: float,
                         counter: int = 0) -> can.Message:
        """The frame of `values` each held to its DBC range (what a sensor whose reading
        leaves its range sends), in one pass; a protected message takes `counter` (the
        sender's own sequence) and its CRC. Anything the precompiled layout does not take
        goes through `encode` after the same saturation (which raises as it does)."""
        spec = self.table.by_name.get(name)
        fast = self._fast.get(name)
        payload = fast.encode_saturated(values, counter) if fast is not None else None
        if spec is None or payload is None:
            rng = self._range_of.get(name, {})
            held = {k: min(max(v, rng[k][0]), rng[k][1]) if k in rng else v
                    for k, v in values.items()}
            return self.encode(name, held, timestamp, counter)
        if spec.protected:
            payload[0] = crc8(spec.frame_id, payload)
        return can.Message(arbitration_id=spec.frame_id, data=payload, is_extended_id=False,
                           timestamp=timestamp, dlc=spec.dlc)

    def decode(self, msg: can.Message, now: float | None = None) -> Decoded | BadFrame:
        """Check id, DLC, CRC and ranges, then decode (no counter state: see RxChecker)."""
        decoded, _ = self._decode(msg, msg.timestamp if now is None else now)
        return decoded

    def _decode(self, msg: can.Message, now: float) -> tuple[Decoded | BadFrame, int | None]:
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame:
            return BadFrame(FrameError.NOT_DATA, fid, None, "error or remote frame", now), None
        row = None if msg.is_extended_id else self._rx.get(fid)
        if row is None:
            ext = "extended " if msg.is_extended_id else ""
            return BadFrame(FrameError.UNKNOWN_ID, fid, None, f"{ext}id 0x{fid:X}", now), None
        spec, fast = row
        data = bytes(msg.data)
        if msg.dlc != spec.dlc or len(data) != spec.dlc:
            detail = f"dlc {msg.dlc} len {len(data)}, expected {spec.dlc}"
            return BadFrame(FrameError.WRONG_DLC, fid, spec.name, detail, now), None
        if spec.protected:
            expected = crc8(fid, data)
            if data[0] != expected:
                detail = f"crc 0x{data[0]:02X}, expected 0x{expected:02X}"
                return BadFrame(FrameError.BAD_CRC, fid, spec.name, detail, now), None
        if fast is not None:
            vals, bad = fast.decode_checked(data)
        else:
            vals = {k: float(v) for k, v in cast(dict[str, float], self._defs[spec.name].decode(
                data, decode_choices=False, scaling=True)).items()}
            bad = next((n for n, lo, hi in self._ranges[spec.name]
                        if not lo - 1e-9 <= vals[n] <= hi + 1e-9), None)
        if bad is not None:
            lo, hi = self._range_of[spec.name][bad]
            detail = f"{bad}={vals[bad]:g} outside [{lo:g}, {hi:g}]"
            return BadFrame(FrameError.OUT_OF_RANGE, fid, spec.name, detail, now), None
        counter = int(vals["AliveCounter"]) if spec.protected else None
        return Decoded(spec.name, vals, now), counter


_COUNTER_ERRORS = {CounterVerdict.REPEATED: FrameError.COUNTER_REPEATED,
                   CounterVerdict.JUMPED: FrameError.COUNTER_JUMPED,
                   CounterVerdict.INVALID: FrameError.COUNTER_JUMPED}


@dataclass
class RxStats:
    """Per-class counts of bad frames, the count of good ones and of held (unconfirmed)
    ones."""

    good: int = 0
    bad: dict[FrameError, int] = field(default_factory=lambda: dict.fromkeys(
        (k for k in FrameError if k is not FrameError.UNCONFIRMED), 0))
    unconfirmed: int = 0

    @property
    def bad_total(self) -> int:
        """All bad frames so far."""
        return sum(self.bad.values())


class RxChecker:
    """Receive path checks: the codec's checks plus alive-counter supervision and counts.

    `plausible(decoded)`, when given, is the last check of a frame that passed all others:
    None to accept it, `UNCONFIRMED_DETAIL` to hold it (`FrameError.UNCONFIRMED`: neither
    stored nor counted as bad), else the reason it is implausible (`FrameError.IMPLAUSIBLE`;
    see `gateway.plausibility`)."""

    def __init__(self, codec: Codec, log_interval_s: float = 5.0,
                 plausible: Callable[[Decoded], str | None] | None = None) -> None:
        self.codec = codec
        self.plausible = plausible
        self.stats = RxStats()
        self.counters: dict[str, CounterState] = {
            s.name: CounterState() for s in codec.table if s.protected}
        self._last_rx: dict[str, float] = {}
        self._rlog = RateLimitedLog(_LOG, log_interval_s)

    def check(self, msg: can.Message, now: float) -> Decoded | BadFrame:
        """Classify `msg` received at `now`; count and log bad frames, never raise."""
        try:
            result, counter = self.codec._decode(msg, now)
        except Exception as exc:  # a decoder bug must not reach the loop
            result = BadFrame(FrameError.OUT_OF_RANGE, msg.arbitration_id, None,
                              f"decoder error: {exc}", now)
            counter = None
        if isinstance(result, Decoded) and counter is not None:
            result = self._check_counter(result, counter, now)
        if isinstance(result, Decoded) and self.plausible is not None:
            try:
                detail = self.plausible(result)
            except Exception as exc:  # a bug in a check must not reach the loop
                detail = f"check error: {exc}"
            if detail is not None:
                fid = self.codec.table.by_name[result.name].frame_id
                kind = (FrameError.UNCONFIRMED if detail == UNCONFIRMED_DETAIL
                        else FrameError.IMPLAUSIBLE)
                result = BadFrame(kind, fid, result.name, detail, now)
        if isinstance(result, BadFrame) and result.kind is FrameError.UNCONFIRMED:
            self.stats.unconfirmed += 1
        elif isinstance(result, BadFrame):
            self.stats.bad[result.kind] += 1
            self._rlog.warning(result.kind.value, "bad frame", kind=result.kind.value,
                               id=f"0x{result.frame_id:X}", detail=result.detail,
                               count=self.stats.bad[result.kind])
        else:
            self.stats.good += 1
        return result

    def _check_counter(self, dec: Decoded, counter: int, now: float) -> Decoded | BadFrame:
        state = self.counters[dec.name]
        spec = self.codec.table.by_name[dec.name]
        last = self._last_rx.get(dec.name)
        if last is not None and spec.timeout_s > 0 and now - last > spec.timeout_s:
            state.reset()
        self._last_rx[dec.name] = now
        verdict = state.update(counter)
        if verdict is not CounterVerdict.OK and verdict is not CounterVerdict.FIRST:
            # (by identity: an Enum's hash is Python code, this runs for every frame)
            return BadFrame(_COUNTER_ERRORS[verdict], spec.frame_id, dec.name,
                            f"counter {counter}", now)
        if not state.valid:
            return BadFrame(FrameError.COUNTER_JUMPED, spec.frame_id, dec.name,
                            f"counter score {state.score}", now)
        return dec

    def spec(self, name: str) -> MessageSpec:
        """The table row of message `name`."""
        return self.codec.table.by_name[name]
