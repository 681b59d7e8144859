"""The residual-risk figures (tests/safety/residual_risk.py) against the real receive
checks, factor by factor, and the README's table against them."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from residual_risk import COUNTER_VALUES, CRC_VALUES, derive, table
from safety_support import CODEC, frame, midrange, resign

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.common.messages import PROTECTION_SIGNALS

PROTECTED = [s for s in CODEC.table if s.protected]
README = Path(__file__).resolve().parents[2] / "README.md"


@pytest.mark.parametrize("spec", PROTECTED, ids=lambda s: s.name)
def test_exactly_one_crc_value_of_256_passes(spec: object) -> None:
    rnd = random.Random(7)
    fid = spec.frame_id  # type: ignore[attr-defined]
    for _ in range(4):
        body = bytes(rnd.randrange(256) for _ in range(7))
        passed = [c for c in range(CRC_VALUES) if not (
            isinstance(r := CODEC.decode(_msg(fid, bytes((c,)) + body)), BadFrame)
            and r.kind is FrameError.BAD_CRC)]
        assert len(passed) == 1


def _msg(fid: int, data: bytes):  # type: ignore[no-untyped-def]
    import can
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, dlc=len(data))


@pytest.mark.parametrize("spec", PROTECTED, ids=lambda s: s.name)
def test_exactly_one_counter_value_of_16_passes_after_a_frame(spec: object) -> None:
    name, fid = spec.name, spec.frame_id  # type: ignore[attr-defined]
    for last in (0, 7, 14):
        base = bytes(frame(name, midrange(name), counter=last).data)
        accepted = 0
        for k in range(COUNTER_VALUES):
            rx = RxChecker(CODEC)
            assert isinstance(rx.check(_msg(fid, base), 0.0), Decoded)
            data = bytearray(base)
            data[1] = (data[1] & 0xF0) | k
            accepted += isinstance(rx.check(_msg(fid, resign(fid, data)), 0.005), Decoded)
        assert accepted == 1


@pytest.mark.parametrize("spec", PROTECTED, ids=lambda s: s.name)
def test_range_fraction_is_what_the_codec_accepts(spec: object) -> None:
    """Every raw value of every signal (the others mid-range) through the codec's check."""
    name, fid = spec.name, spec.frame_id  # type: ignore[attr-defined]
    msg_def = CODEC.db.get_message_by_name(name)
    fraction = 1.0
    for sig in msg_def.signals:
        if sig.name in PROTECTION_SIGNALS:
            continue
        raw = msg_def.encode({**midrange(name), "AliveCounter": 0, "CRC": 0},
                             scaling=True, strict=False)
        raw_values = dict(msg_def.decode(raw, scaling=False, decode_choices=False))
        n = 1 << sig.length
        lo = -(n >> 1) if sig.is_signed else 0
        ok = 0
        for r in range(lo, lo + n):
            data = msg_def.encode({**raw_values, sig.name: r}, scaling=False, strict=False)
            ok += isinstance(CODEC.decode(_msg(fid, resign(fid, data))), Decoded)
        fraction *= ok / n
    row = next(r for r in derive(CODEC) if r.name == name)
    assert row.p_range == pytest.approx(fraction, rel=1e-12)
    assert row.per_frame == pytest.approx(fraction / CRC_VALUES / COUNTER_VALUES, rel=1e-12)


def test_readme_states_the_derived_figures() -> None:
    assert table(derive(CODEC)) in README.read_text()
