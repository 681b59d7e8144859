"""Fixtures for the SocketCAN test tier (tests that need a real vcan0).

Every test under tests/vcan is marked `vcan`. The default pytest options deselect that
marker (`-m 'not vcan'`); `pytest -m vcan tests/vcan` selects it. Where there is no usable
vcan0 (a kernel without CAN, or no vcan0 link) the tests are skipped with the reason, so
the skips show in the report. `bash tests/vcan/run_in_vm.sh` runs the tier inside a
throwaway VM that has a real vcan0.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest

HERE = Path(__file__).resolve().parent
CHANNEL = "vcan0"

# A frame the candump fixture sends until it sees it in its log: the proof that candump
# has bound its socket. Tests ignore this id (CandumpLog.frames() drops it).
PROBE_ID = 0x1FFFFFF0
PROBE_DATA = bytes.fromhex("C0FFEE")

# `(1797218275.991792) vcan0 123#DEADBEEF` (candump -L; extended ids print 8 hex digits,
# remote frames `123#R`, CAN FD `123##<flags><data>`).
CANDUMP_LINE = re.compile(
    r"^\((?P<ts>\d+\.\d+)\) (?P<chan>\S+) (?P<id>[0-9A-F]{3}|[0-9A-F]{8})#(?P<rest>.*)$"
)


def vcan_unavailable_reason(channel: str = CHANNEL) -> str | None:
    """Why `channel` cannot be used for SocketCAN tests here, or None if it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel has no SocketCAN: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {exc}"
    try:
        sock.bind((channel,))
    except OSError as exc:
        return f"no {channel} link on this machine: bind failed: {exc}"
    finally:
        sock.close()
    return None


_UNAVAILABLE_HINT = "run `bash tests/vcan/run_in_vm.sh` for a VM with a real vcan0"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark everything under tests/vcan `vcan`; skip it with the reason where vcan0 is unusable.

    tryfirst: the marks must be on the items before `-m` deselects by mark.
    """
    ours = [item for item in items if HERE in Path(str(item.path)).resolve().parents]
    if not ours:
        return
    reason = vcan_unavailable_reason()
    for item in ours:
        item.add_marker(pytest.mark.vcan)
        if reason is not None:
            item.add_marker(pytest.mark.skip(reason=f"{reason}; {_UNAVAILABLE_HINT}"))


def pytest_report_header(config: pytest.Config) -> list[str] | None:
    """Inside the test VM: how long Python, pytest and the heavy imports took to start.

    The runner exports QUADGW_VCAN_T0 (guest clock just before starting Python) and
    QUADGW_VCAN_RESULTS; the figures go to the header and to guest-imports.txt there.
    It also checks that the project's packages import in the guest.
    """
    t0 = os.environ.get("QUADGW_VCAN_T0")
    if not t0:
        return None
    figures = {"startup_s": time.time() - float(t0)}
    # `can` first: the tests need it anyway, and it drags in most of the rest.
    for name in ("can", "numpy", "cantools", "casadi"):
        start = time.perf_counter()
        importlib.import_module(name)
        figures[f"import_{name}_s"] = time.perf_counter() - start
    start = time.perf_counter()
    error = ""
    try:
        for name in ("dbc", "gateway", "nmpc", "sim"):
            importlib.import_module(name)
    except ImportError as exc:
        error = repr(exc)
    figures["import_project_s"] = time.perf_counter() - start
    heavy = sum(figures[f"import_{name}_s"] for name in ("can", "numpy", "cantools", "casadi"))
    if error:
        where = f"PROJECT NOT IMPORTABLE: {error}"
    else:
        where = f"gateway imported from {Path(sys.modules['gateway'].__file__ or '?').parent}"
    lines = [
        f"vcan guest: python+pytest startup {figures['startup_s']:.1f} s, "
        f"import can/numpy/cantools/casadi {heavy:.1f} s "
        f"(can {figures['import_can_s']:.1f} s), project packages "
        f"{figures['import_project_s']:.1f} s",
        f"vcan guest: {where}",
    ]
    results = os.environ.get("QUADGW_VCAN_RESULTS")
    if results:
        text = "".join(f"{k}={v:.2f}\n" for k, v in figures.items())
        Path(results, "guest-imports.txt").write_text(
            text + (f"import_error={error}\n" if error else "")
        )
    return lines


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The SocketCAN channel of this tier."""
    return CHANNEL


@dataclass
class BackgroundProcess:
    """A process started in its own process group, stdout and stderr going to `log_path`."""

    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes]
    _log: IO[bytes] = field(repr=False)

    def read_log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM the whole process group, SIGKILL it after `timeout`; return the exit status."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout)
        else:
            # The leader is gone; anything it left in its group goes too.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        self._log.close()
        return self.proc.returncode


StartBackground = Callable[..., BackgroundProcess]


@pytest.fixture
def background(tmp_path: Path) -> Iterator[StartBackground]:
    """Factory: `background(argv, name=None, **popen_kwargs)` starts a process whose output
    goes to `<tmp_path>/<name>.log`; every process started is killed (process group) at
    teardown."""
    started: list[BackgroundProcess] = []

    def start(argv: Sequence[str], name: str | None = None, **kwargs: Any) -> BackgroundProcess:
        argv = [str(a) for a in argv]
        log_path = tmp_path / f"{name or Path(argv[0]).name}.log"
        log = log_path.open("wb")
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            **kwargs,
        )
        bp = BackgroundProcess(argv, log_path, proc, log)
        started.append(bp)
        return bp

    yield start
    for bp in reversed(started):
        bp.stop()


@dataclass(frozen=True)
class CandumpFrame:
    timestamp: float
    channel: str
    can_id: str  # as printed: 3 hex digits (standard) or 8 (extended)
    data: str  # what follows '#'
    line: str


class CandumpLog:
    """`candump -L <channel>` running in the background, its log file and parsing helpers."""

    def __init__(self, process: BackgroundProcess, channel: str) -> None:
        self.process = process
        self.channel = channel
        self.path = process.log_path

    def lines(self) -> list[str]:
        return [ln for ln in self.process.read_log().splitlines() if ln.strip()]

    def frames(self, include_probe: bool = False) -> list[CandumpFrame]:
        out = []
        for ln in self.lines():
            m = CANDUMP_LINE.match(ln)
            if not m:
                continue
            if not include_probe and int(m["id"], 16) == PROBE_ID and len(m["id"]) == 8:
                continue
            out.append(CandumpFrame(float(m["ts"]), m["chan"], m["id"], m["rest"], ln))
        return out

    def wait_for(self, pattern: str | re.Pattern[str], timeout: float = 10.0) -> re.Match[str]:
        """Wait until a log line matches `pattern` (re.search); fail with the log if not."""
        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        deadline = time.monotonic() + timeout
        while True:
            for ln in self.lines():
                m = rx.search(ln)
                if m:
                    return m
            if not self.process.running():
                pytest.fail(
                    f"candump exited ({self.process.proc.returncode}) before {rx.pattern!r}:\n"
                    f"{self.process.read_log()}"
                )
            if time.monotonic() > deadline:
                pytest.fail(
                    f"no candump line matched {rx.pattern!r} in {timeout} s:\n"
                    f"{self.process.read_log()}"
                )
            time.sleep(0.05)


def _send_probe(channel: str) -> None:
    import can

    with can.Bus(interface="socketcan", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=True, data=PROBE_DATA))


@pytest.fixture
def candump(background: StartBackground, vcan_channel: str) -> Iterator[CandumpLog]:
    """`candump -L vcan0` logging to a file, ready (its socket bound) when the test starts."""
    argv = ["candump", "-L", vcan_channel]
    try:
        proc = background(argv, name="candump")
    except FileNotFoundError:
        pytest.skip("candump not found (install can-utils)")
    log = CandumpLog(proc, vcan_channel)
    probe = re.compile(rf"\) {re.escape(vcan_channel)} {PROBE_ID:08X}#{PROBE_DATA.hex().upper()}$")
    deadline = time.monotonic() + 15.0
    while not any(probe.search(ln) for ln in log.lines()):
        if not proc.running():
            pytest.fail(f"candump exited ({proc.proc.returncode}) at start:\n{proc.read_log()}")
        if time.monotonic() > deadline:
            pytest.fail(f"candump did not log its probe frame within 15 s:\n{proc.read_log()}")
        _send_probe(vcan_channel)
        time.sleep(0.1)
    yield log
