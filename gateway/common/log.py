"""Structured, rate-limited log lines: `level component message key=value ...` on stderr."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable

_FMT = "%(asctime)s %(levelname)s %(name)s %(message)s"


def setup(level: str = "info", stream: object = None) -> None:
    """Configure the root logger once: one line per record, flushed immediately."""
    handler = logging.StreamHandler(stream or sys.stderr)  # type: ignore[arg-type]
    handler.setFormatter(logging.Formatter(_FMT))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def kv(message: str, **fields: object) -> str:
    """Format `message key=value ...` with stable key order."""
    parts = [message] + [f"{k}={_fmt(v)}" for k, v in fields.items()]
    return " ".join(parts)


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    text = str(value)
    return f'"{text}"' if " " in text else text


class RateLimitedLog:
    """Log a repeated event at most once per `interval_s` per key, with the count suppressed."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._logger, self._interval, self._clock = logger, interval_s, clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, level: int, key: str, message: str, **fields: object) -> bool:
        """Emit unless `key` was logged within the interval; return whether it was emitted."""
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self._interval:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        self._last[key] = now
        skipped = self._suppressed.pop(key, 0)
        if skipped:
            fields["suppressed"] = skipped
        self._logger.log(level, kv(message, **fields))
        return True

    def warning(self, key: str, message: str, **fields: object) -> bool:
        """Rate-limited warning."""
        return self.log(logging.WARNING, key, message, **fields)


_PROGRESS: list[Callable[[str], None]] = []


def on_progress(sink: Callable[[str], None] | None) -> None:
    """Where `progress` lines go (the command line prints them on stderr); None: the log."""
    _PROGRESS[:] = [] if sink is None else [sink]


def progress(text: str) -> None:
    """A line that tells a waiting user what is happening (a compile, a long step)."""
    if _PROGRESS:
        _PROGRESS[0](text)
    else:
        logging.getLogger("quadgw.progress").info(text)
