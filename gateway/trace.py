"""Record CAN frames to a trace file without ever blocking the sender.

`TraceRecorder` is a python-can `Listener` (so it can sit on a `Notifier`) that the control
loop may also call directly (`record(msg)`): frames go onto a bounded queue, a writer
thread hands them to python-can's writer for the file extension (`can.Logger`, or
`can.SizedRotatingLogger` when `max_bytes` > 0). When the queue is full the frame is
dropped and counted, never waited for. Each frame keeps its own timestamp, so a run
stamped with simulated time gives a byte-identical candump `.log` file every time (the
`.log` writer adds no header; `.asc`, `.blf` and `.mf4` headers carry the wall-clock date).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import can
from can.io.generic import TextIOMessageWriter

from gateway.common import mf4
from gateway.common.log import RateLimitedLog, kv

_LOG = logging.getLogger("quadgw.trace")

WRITE_FORMATS = (".log", ".asc", ".blf", ".mf4", ".csv", ".trc")
"""Extensions `TraceRecorder` writes (python-can writers; .mf4 through asammdf)."""
ROTATING_FORMATS = (".log", ".asc", ".blf", ".csv")
"""Extensions python-can's `SizedRotatingLogger` can rotate by size."""

DEFAULT_QUEUE_SIZE = 65536
_FLUSH_INTERVAL_S = 1.0
_STOP = object()


class TraceError(ValueError):
    """The trace file cannot be written in the requested way (format, rotation)."""


def check_trace_target(path: str | Path, max_bytes: int = 0) -> None:
    """Raise TraceError unless `path` names a format (and rotation) the recorder writes."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in WRITE_FORMATS:
        raise TraceError(f"{p.name}: unsupported trace format {suffix or '(none)'}; "
                         f"use one of {', '.join(WRITE_FORMATS)}")
    if max_bytes < 0:
        raise TraceError(f"max_bytes must be >= 0, got {max_bytes}")
    if max_bytes > 0 and suffix not in ROTATING_FORMATS:
        raise TraceError(f"{p.name}: size rotation supports only "
                         f"{', '.join(ROTATING_FORMATS)}")
    if p.is_dir():
        raise TraceError(f"{p}: is a folder, not a trace file")


class TraceRecorder(can.Listener):
    """Bounded-queue trace writer: `record()` never blocks; `stop()` flushes and closes."""

    def __init__(self, path: str | Path, max_bytes: int = 0,
                 queue_size: int = DEFAULT_QUEUE_SIZE) -> None:
        self.path = Path(path)
        check_trace_target(self.path, max_bytes)
        if queue_size < 1:
            raise TraceError(f"queue_size must be >= 1, got {queue_size}")
        self.max_bytes = max_bytes
        mf4.require_for(self.path)
        try:
            self._writer: can.io.generic.MessageWriter = (
                can.SizedRotatingLogger(self.path, max_bytes=max_bytes) if max_bytes > 0
                else can.Logger(self.path))
        except OSError as exc:
            raise TraceError(f"{self.path}: cannot write ({exc.strerror or exc})") from exc
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._closed = False
        self._dropped = 0
        self._written = 0
        self._errors = 0
        self._rlog = RateLimitedLog(_LOG, 5.0)
        self._thread = threading.Thread(target=self._run, name="trace-writer", daemon=True)
        self._thread.start()

    # --- producer side (any thread, never blocks) ---

    def record(self, msg: can.Message) -> bool:
        """Queue `msg` for writing; False (and counted in `dropped`) if full or stopped.

        The message is written later by reference: do not modify it after recording.
        """
        if not self._closed:
            try:
                self._queue.put_nowait(msg)
                return True
            except queue.Full:
                pass
        with self._lock:
            self._dropped += 1
        return False

    def on_message_received(self, msg: can.Message) -> None:
        """Listener interface: `record(msg)`."""
        self.record(msg)

    def on_error(self, exc: Exception) -> None:
        """Listener interface: a receive error on the Notifier thread is logged, not fatal."""
        with self._lock:
            self._errors += 1
        self._rlog.warning("rx", "receive error while recording", error=repr(exc))

    # --- counters ---

    @property
    def dropped(self) -> int:
        """Frames not recorded: queue full, or offered after `stop()`."""
        with self._lock:
            return self._dropped

    @property
    def written(self) -> int:
        """Frames handed to the file writer so far."""
        with self._lock:
            return self._written

    @property
    def errors(self) -> int:
        """Receive errors reported through `on_error` plus frames the writer failed on."""
        with self._lock:
            return self._errors

    @property
    def pending(self) -> int:
        """Frames queued and not yet written (approximate)."""
        return self._queue.qsize()

    # --- writer thread ---

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=_FLUSH_INTERVAL_S)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if isinstance(item, can.Message):
                self._write(item)
            now = time.monotonic()
            if now - last_flush >= _FLUSH_INTERVAL_S:
                self._flush()
                last_flush = now

    def _write(self, msg: can.Message) -> None:
        try:
            self._writer.on_message_received(msg)
        except Exception as exc:  # a bad frame or a full disk must not kill the thread
            with self._lock:
                self._errors += 1
            self._rlog.warning("write", "trace write failed", path=self.path.name,
                               error=repr(exc))
            return
        with self._lock:
            self._written += 1

    def _flush(self) -> None:
        """Push text writers' buffers to the OS (binary writers buffer by design)."""
        writer = self._writer
        if isinstance(writer, can.SizedRotatingLogger):
            writer = writer.writer
        if isinstance(writer, TextIOMessageWriter):
            try:
                writer.file.flush()
            except (OSError, ValueError) as exc:
                self._rlog.warning("flush", "trace flush failed", error=repr(exc))

    def stop(self) -> None:
        """Write every queued frame, close the file and log the counts; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        while self._thread.is_alive():
            try:
                self._queue.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                continue
        self._thread.join()
        late = 0
        while True:  # offered by a racing record() after the stop marker
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
            late += 1
        with self._lock:
            self._dropped += late
        self._writer.stop()
        fields: dict[str, object] = {"path": self.path.name, "written": self.written,
                                     "dropped": self.dropped}
        if self.errors:
            fields["errors"] = self.errors
        level = logging.WARNING if self.dropped or self.errors else logging.INFO
        _LOG.log(level, kv("trace closed", **fields))

    def __enter__(self) -> TraceRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
