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
import shutil
import socket
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from vcan_bench import VcanBench
from vcan_frames import (
    CANDUMP_LINE,
    CHANNEL,
    DEFAULT_SCALES,
    PROBE_DATA,
    PROBE_ID,
    await_probe,
)
from vcan_procs import BackgroundProcess, StartBackground, start_process

HERE = Path(__file__).resolve().parent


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
    # The tests on the closed-loop bench (plant, daemon and candump running on vcan0 for the
    # whole session) go last, in file order: the others want a quiet bus.
    on_bench = [item for item in ours if "vcan_bench" in getattr(item, "fixturenames", ())]
    if on_bench:
        later = set(on_bench)
        items[:] = [item for item in items if item not in later] + on_bench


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


@pytest.fixture
def background(tmp_path: Path) -> Iterator[StartBackground]:
    """Factory: `background(argv, name=None, **popen_kwargs)` starts a process whose output
    goes to `<tmp_path>/<name>.log`; every process started is killed (process group) at
    teardown."""
    started: list[BackgroundProcess] = []

    def start(argv: Sequence[str], name: str | None = None, **kwargs: Any) -> BackgroundProcess:
        log_path = tmp_path / f"{name or Path(str(argv[0])).name}.log"
        bp = start_process(argv, log_path, **kwargs)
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
    why = await_probe(proc, lambda: any(probe.search(ln) for ln in log.lines()), vcan_channel,
                      15.0, 0.1)
    if why:
        pytest.fail(f"{why} at start:\n{proc.read_log()}")
    yield log


# --- the closed-loop bench: plant, gateway daemon and candump as processes on vcan0 ------
#
# Starting Python in the test VM costs about a minute (imports), so the closed-loop and
# fault tests share one bench for the whole session: one `candump -D -L vcan0` (it
# survives the link going down), one `quadgw plant --loop` at a time and one `quadgw run`
# at a time. The pytest process reads the candump log incrementally and decodes the
# gateway's frames with the project's codec. Tests that use `vcan_bench` run last, in file
# order (see pytest_collection_modifyitems); each leaves the bench usable for the next.


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("vcan", "vcan0 tier")
    group.addoption(
        "--time-scale", default=None, metavar="S|auto",
        help="time scale of the plant and the daemon on vcan0 (default auto: the smallest "
             "of --vcan-scales at which both keep their deadlines; env QUADGW_VCAN_TIME_SCALE)")
    default = ",".join(f"{s:g}" for s in DEFAULT_SCALES)
    group.addoption(
        "--vcan-scales", default=None, metavar="S1,S2,...",
        help=f"candidate time scales for auto (default {default}; env QUADGW_VCAN_SCALES)")


@pytest.fixture(scope="session")
def vcan_bench(tmp_path_factory: pytest.TempPathFactory, pytestconfig: pytest.Config
               ) -> Iterator[VcanBench]:
    """The session's closed-loop bench on vcan0 (skipped without candump/cansend)."""
    for tool in ("candump", "cansend", "cangen"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not found (install can-utils)")
    bench = VcanBench(tmp_path_factory.mktemp("bench"), CHANNEL, pytestconfig)
    _BENCHES.append(bench)
    try:
        yield bench
    finally:
        bench.close()
        _write_summary(bench)


def _write_summary(bench: VcanBench) -> None:
    results = os.environ.get("QUADGW_VCAN_RESULTS")
    if results and bench.notes:
        with contextlib.suppress(OSError):
            Path(results, "vcan-bench.txt").write_text("\n".join(bench.notes) + "\n")


_BENCHES: list[VcanBench] = []


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config
                            ) -> None:
    """The bench's figures (time scale choice, overruns, KPI margins, fault latencies)."""
    notes = [n for b in _BENCHES for n in b.notes]
    if notes:
        terminalreporter.section("vcan0 closed-loop bench")
        for line in notes:
            terminalreporter.write_line(line)
