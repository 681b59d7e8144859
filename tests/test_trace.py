"""TraceRecorder (bounded, never blocking, every python-can format) and `quadgw log`."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import can
import pytest

from gateway.tools.analyze import iter_frames
from gateway.tools.logcmd import Backoff, record_bus
from gateway.trace import TraceError, TraceRecorder


def _frames(n: int = 60, t0: float = 1000.0) -> list[can.Message]:
    out = [can.Message(timestamp=t0 + 0.01 * k, arbitration_id=0x200 + k % 4,
                       data=bytes((k + i) % 256 for i in range(8)), is_extended_id=False,
                       channel="vcan0")
           for k in range(n)]
    out.append(can.Message(timestamp=t0 + 0.01 * n, arbitration_id=0x1ABCDE0,
                           data=b"\x01\x02\x03", is_extended_id=True, channel="vcan0"))
    return out


def _write(path: Path, frames: list[can.Message], **kw: Any) -> TraceRecorder:
    rec = TraceRecorder(path, **kw)
    for m in frames:
        assert rec.record(m)
    rec.stop()
    return rec


@pytest.mark.parametrize("ext", [".log", ".asc", ".blf", ".mf4", ".csv", ".trc"])
def test_round_trip_every_format(tmp_path: Path, ext: str) -> None:
    frames = _frames()
    path = tmp_path / f"trace{ext}"
    rec = _write(path, frames)
    assert rec.written == len(frames) and rec.dropped == 0
    back = list(iter_frames(path))
    assert len(back) == len(frames)
    for a, b in zip(frames, back, strict=True):
        assert (b.arbitration_id, b.is_extended_id, b.dlc, bytes(b.data)) == (
            a.arbitration_id, a.is_extended_id, a.dlc, bytes(a.data))
        # .asc and .blf store time relative to the first frame
        assert b.timestamp - back[0].timestamp == pytest.approx(
            a.timestamp - frames[0].timestamp, abs=2e-6)


def test_log_files_are_byte_identical_across_runs(tmp_path: Path) -> None:
    _write(tmp_path / "a.log", _frames())
    _write(tmp_path / "b.log", _frames())
    first = (tmp_path / "a.log").read_bytes()
    assert first == (tmp_path / "b.log").read_bytes()
    assert first.startswith(b"(1000.000000) vcan0 200#")


def test_full_queue_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    rec = TraceRecorder(tmp_path / "t.log", queue_size=10)
    release = threading.Event()
    writer = rec._writer
    original = writer.on_message_received

    def slow(msg: can.Message) -> None:
        release.wait(5.0)
        original(msg)

    writer.on_message_received = slow  # type: ignore[method-assign]
    frames = _frames(200)
    start = time.perf_counter()
    accepted = sum(rec.record(m) for m in frames)
    elapsed = time.perf_counter() - start
    assert elapsed < 0.5
    assert accepted <= 11  # the queue plus the frame the writer holds
    assert rec.dropped == len(frames) - accepted
    release.set()
    rec.stop()
    assert rec.written == accepted
    assert len((tmp_path / "t.log").read_text().splitlines()) == accepted


def test_stop_flushes_is_idempotent_and_later_frames_count_as_dropped(tmp_path: Path) -> None:
    path = tmp_path / "t.log"
    rec = TraceRecorder(path)
    for m in _frames(500):
        rec.record(m)
    rec.stop()
    assert len(path.read_text().splitlines()) == 501 == rec.written
    rec.stop()
    assert not rec.record(_frames(1)[0])
    assert rec.dropped == 1


def test_listener_on_a_notifier_survives_errors(tmp_path: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "n.log"
    rec = TraceRecorder(path)
    with can.Bus(interface="virtual", channel="trace-notifier") as rx, \
            can.Bus(interface="virtual", channel="trace-notifier") as tx:
        notifier = can.Notifier(rx, [rec], timeout=0.05)
        for m in _frames(20):
            tx.send(m)
        rec.on_error(can.CanOperationError("Network is down"))  # logged, not raised
        deadline = time.monotonic() + 5.0
        while rec.written + rec.pending < 21 and time.monotonic() < deadline:
            time.sleep(0.01)
        notifier.stop()
    rec.stop()
    assert rec.written == 21 and rec.errors == 1
    assert "receive error" in caplog.text


def test_rotation_and_format_errors(tmp_path: Path) -> None:
    _write(tmp_path / "r.log", _frames(400), max_bytes=4000)
    files = sorted(tmp_path.glob("r*.log"))
    assert len(files) > 2
    assert sum(len(f.read_text().splitlines()) for f in files) == 401
    with pytest.raises(TraceError, match="rotation"):
        TraceRecorder(tmp_path / "x.mf4", max_bytes=1000)
    with pytest.raises(TraceError, match="unsupported"):
        TraceRecorder(tmp_path / "x.pcap")


# --- quadgw log ---------------------------------------------------------------------------


class _FakeBus:
    """Yields its frames, then raises like a SocketCAN bus whose link went down."""

    def __init__(self, frames: list[can.Message], fail_after: bool,
                 stop: threading.Event | None = None) -> None:
        self.frames, self.fail_after, self.stop, self.closed = list(frames), fail_after, stop, 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.frames:
            return self.frames.pop(0)
        if self.fail_after:
            raise can.CanOperationError("Failed to receive: [Errno 100] Network is down")
        if self.stop is not None:
            self.stop.set()
        return None

    def shutdown(self) -> None:
        self.closed += 1


def test_record_bus_reopens_after_link_down(tmp_path: Path,
                                            caplog: pytest.LogCaptureFixture) -> None:
    frames = _frames(6)
    stop = threading.Event()
    first = _FakeBus(frames[:3], fail_after=True)
    second = _FakeBus(frames[3:], fail_after=False, stop=stop)
    opened: Iterator[Any] = iter([first, can.CanInitializationError("down"),
                                  can.CanInitializationError("down"), second])

    def open_bus() -> can.BusABC:
        item = next(opened)
        if isinstance(item, Exception):
            raise item
        return cast(can.BusABC, item)

    rec = TraceRecorder(tmp_path / "l.log")
    with caplog.at_level(logging.INFO):
        stats = record_bus(open_bus, rec, stop, duration_s=10.0,
                           backoff=Backoff(0.001, 0.004))
    rec.stop()
    assert stats.received == 7 and stats.outages == 1 and stats.reopen_attempts == 3
    assert first.closed == 1 and second.closed == 1
    assert caplog.text.count("link down") == 1 and "link up again" in caplog.text
    assert len((tmp_path / "l.log").read_text().splitlines()) == 7


def test_record_bus_stops_after_duration(tmp_path: Path) -> None:
    rec = TraceRecorder(tmp_path / "d.log")
    lines: list[str] = []
    with can.Bus(interface="virtual", channel="trace-duration") as bus:
        stats = record_bus(lambda: bus, rec, threading.Event(), duration_s=0.3,
                           progress=lines.append, progress_interval_s=0.1, bus=bus)
    rec.stop()
    assert 0.25 < stats.elapsed_s < 2.0 and stats.received == 0
    assert lines and "frames=0" in lines[0]


_LOGGER_SCRIPT = textwrap.dedent("""
    import sys, threading, time
    import can
    from can.interfaces import virtual
    from gateway.cli import main

    CHANNEL, N = "quadgw-log-test", {n}

    def sender():
        with can.Bus(interface="virtual", channel=CHANNEL) as bus:
            while len(virtual.channels.get(CHANNEL, [])) < 2:  # the logger's bus is open
                time.sleep(0.01)
            for k in range(N):
                bus.send(can.Message(arbitration_id=0x200, data=bytes([k % 256] * 8),
                                     is_extended_id=False))
        print("SENT", flush=True)

    threading.Thread(target=sender, daemon=True).start()
    sys.exit(main(["log", "--interface", "virtual", "--channel", CHANNEL,
                   "--out", sys.argv[1], "--progress-interval", "0.2"]))
""")


def test_quadgw_log_records_and_exits_0_on_sigterm(tmp_path: Path) -> None:
    n = 300
    out, err = tmp_path / "rec.log", tmp_path / "stderr.txt"
    script = tmp_path / "run_logger.py"
    script.write_text(_LOGGER_SCRIPT.format(n=n))
    with err.open("w") as err_fh:
        proc = subprocess.Popen([sys.executable, str(script), str(out)],
                                stdout=subprocess.PIPE, stderr=err_fh, text=True)
        try:
            deadline = time.monotonic() + 20.0
            while f"frames={n}" not in err.read_text():
                assert proc.poll() is None, err.read_text()
                assert time.monotonic() < deadline, err.read_text()
                time.sleep(0.05)
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(10.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.stdout is not None and "SENT" in proc.stdout.read()
    stderr = err.read_text()
    assert rc == 0, stderr
    assert "log done" in stderr and f"written={n}" in stderr
    lines = out.read_text().splitlines()
    assert len(lines) == n
    assert lines[-1].endswith(f"200#{bytes([(n - 1) % 256] * 8).hex().upper()} R")


def test_quadgw_log_bad_output_format_exits_2(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.cli import main

    rc = main(["log", "--interface", "virtual", "--channel", "x", "--out",
               str(tmp_path / "x.pcap"), "--duration", "0.1"])
    assert rc == 2 and "unsupported" in capsys.readouterr().err
