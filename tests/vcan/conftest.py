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
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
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


def start_process(argv: Sequence[object], log_path: Path, **kwargs: Any) -> BackgroundProcess:
    """Start `argv` in its own process group, stdout and stderr to `log_path`, no stdin."""
    args = [str(a) for a in argv]
    log = log_path.open("wb")
    proc = subprocess.Popen(
        args,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        **kwargs,
    )
    return BackgroundProcess(args, log_path, proc, log)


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


# --- the closed-loop bench: plant, gateway daemon and candump as processes on vcan0 ------
#
# Starting Python in the test VM costs about a minute (imports), so the closed-loop and
# fault tests share one bench for the whole session: one `candump -D -L vcan0` (it
# survives the link going down), one `quadgw plant --loop` at a time and one `quadgw run`
# at a time. The pytest process reads the candump log incrementally and decodes the
# gateway's frames with the project's codec. Tests that use `vcan_bench` run last, in file
# order (see pytest_collection_modifyitems); each leaves the bench usable for the next.

DEFAULT_SCALES = (5.0, 10.0, 20.0, 40.0)
OVERRUN_LIMIT = 0.01  # overruns (and deadline misses) allowed, as a share of cycles
SCENARIO = "zebra-bump"
# A lap is recorded for this long (simulated s): zebra-bump's KPI window (1 m before the
# front axle meets the bump to 3 m after the rear axle leaves it) ends at about 6.2 s.
RECORD_S = 7.0
PLANT_IDS = frozenset({0x100, 0x110, 0x200, 0x210, 0x220, 0x301, 0x302, 0x308, 0x309, 0x30A})
GW_IDS = frozenset({0x120, 0x130})
ID_CORRECTION, ID_STATUS, ID_WHEELS, ID_VCU = 0x120, 0x130, 0x200, 0x100
STATE_NAMES = {0: "INIT", 1: "STANDBY", 2: "ACTIVE", 3: "FAULT"}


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


def _scale_choice(config: pytest.Config) -> tuple[float | None, tuple[float, ...]]:
    """(forced scale or None for auto, candidates) from the options or the environment."""
    forced = config.getoption("time_scale", default=None) or os.environ.get(
        "QUADGW_VCAN_TIME_SCALE")
    listed = config.getoption("vcan_scales", default=None) or os.environ.get("QUADGW_VCAN_SCALES")
    scales = tuple(float(x) for x in listed.split(",")) if listed else DEFAULT_SCALES
    if forced and str(forced).lower() != "auto":
        return float(forced), (float(forced),)
    return None, tuple(sorted(scales))


@dataclass(frozen=True)
class BusFrame:
    """One frame of a candump -L log (or a python-can .log trace)."""

    ts: float
    can_id: int
    extended: bool
    data: bytes
    remote: bool = False
    rx: bool = True  # python-can traces mark frames R (received) or T (sent by the recorder)

    def message(self, timestamp: float | None = None) -> Any:
        import can

        return can.Message(timestamp=self.ts if timestamp is None else timestamp,
                           arbitration_id=self.can_id, is_extended_id=self.extended,
                           is_remote_frame=self.remote, data=self.data, dlc=len(self.data),
                           is_rx=self.rx)

    def text(self) -> str:
        """`ID#DATA` as cansend takes it."""
        width = 8 if self.extended else 3
        return f"{self.can_id:0{width}X}#{self.data.hex().upper()}"


def parse_log_line(line: str) -> BusFrame | None:
    """A candump -L line, or None (CAN FD and malformed lines are None too)."""
    m = CANDUMP_LINE.match(line.rstrip("\n"))
    if not m:
        return None
    rest, ident = m["rest"], m["id"]
    direction = rest.rsplit(" ", 1)[-1] if " " in rest else ""
    body = rest.split(" ", 1)[0]
    if body.startswith("#"):  # CAN FD
        return None
    remote = body.startswith("R")
    try:
        data = b"" if remote else bytes.fromhex(body)
    except ValueError:
        return None
    return BusFrame(float(m["ts"]), int(ident, 16), len(ident) == 8, data, remote,
                    direction != "T")


class LogTail:
    """Reads the complete lines a growing log file got since the last call."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self._rest = b""

    def read(self) -> list[BusFrame]:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._pos)
                chunk = fh.read()
        except FileNotFoundError:
            return []
        self._pos += len(chunk)
        lines = (self._rest + chunk).split(b"\n")
        self._rest = lines.pop()
        frames = []
        for raw in lines:
            frame = parse_log_line(raw.decode(errors="replace"))
            if frame is not None:
                frames.append(frame)
        return frames


def read_log_frames(path: Path) -> list[BusFrame]:
    """Every complete line of a candump-format file (a partial last line is left out)."""
    return LogTail(path).read()


def solver_budget_failures(log: str) -> int:
    """NMPC solves over budget as far as the daemon's (rate-limited) log tells."""
    counts = re.findall(r" solver failure status=budget count=(\d+)", log)
    return max((int(c) for c in counts), default=0)


def log_fields(text: str, marker: str) -> dict[str, float] | None:
    """The key=value numbers of the last log line containing `marker` (None if none)."""
    found = None
    for line in text.splitlines():
        if marker in line:
            found = line
    if found is None:
        return None
    out = {}
    for key, value in re.findall(r"(\w+)=(-?[\d.]+(?:e[-+]?\d+)?)\b", found.split(marker, 1)[1]):
        out[key] = float(value)
    return out


@dataclass(frozen=True)
class Correction:
    ts: float
    value: float
    active: bool


@dataclass(frozen=True)
class Status:
    ts: float
    state: int
    faults: int

    @property
    def state_name(self) -> str:
        return STATE_NAMES.get(self.state, str(self.state))


@dataclass
class DaemonRun:
    """One `quadgw run` process on the bench."""

    kind: str
    scale: float
    proc: BackgroundProcess
    trace: Path
    launched: float  # time.time() at Popen
    started: float = 0.0  # time.time() when it logged `started`
    stopped: dict[str, float] | None = None
    returncode: int | None = None
    stop_signal_at: float = 0.0

    @property
    def name(self) -> str:
        return self.proc.log_path.stem


@dataclass
class PlantRun:
    """One `quadgw plant --loop` process on the bench."""

    scale: float
    proc: BackgroundProcess
    launched: float
    first_frame: float = 0.0
    stopped: dict[str, float] | None = None

    def late(self) -> bool:
        """Whether the plant logged a late step (its first late step is always logged)."""
        return "plant step late" in self.proc.read_log()


@dataclass
class Lap:
    """One complete lap of the scenario as recorded on vcan0 (wall-clock timestamps)."""

    label: str
    scale: float
    period: float  # the plant's step and the gateway's period, simulated seconds
    t0: float  # bus time of the lap's first WheelSpeeds frame
    frames: list[BusFrame]
    wheel_ts: list[float]
    correction_ts: list[float]
    corrections: list[Correction]

    def sim(self, ts: float) -> float:
        """Simulated seconds since the lap's start."""
        return (ts - self.t0) / self.scale

    def misses(self) -> int:
        """Wheel-speed periods in which no GW_TorqueCorrection frame went out.

        The daemon places its deadlines just after the wheel-speed frame, so every period
        between two of them holds exactly one correction frame while the loop keeps its
        deadlines; a period without one is a cycle that did not finish within its period
        (an overrun, or a cycle longer than a period). A conservative count of overruns.
        """
        import bisect

        missed = 0
        for a, b in zip(self.wheel_ts, self.wheel_ts[1:], strict=False):
            i = bisect.bisect_left(self.correction_ts, a)
            if i >= len(self.correction_ts) or self.correction_ts[i] >= b:
                missed += 1
        return missed

    def max_wheel_gap(self) -> float:
        """The longest gap between wheel-speed frames, in plant periods (1 = on time)."""
        gaps = [b - a for a, b in zip(self.wheel_ts, self.wheel_ts[1:], strict=False)]
        return max(gaps) / (self.period * self.scale) if gaps else math.inf

    def scaled_lines(self) -> list[str]:
        """The lap as candump -L lines with simulated time (t0 -> 1000 s)."""
        return [f"({1000.0 + self.sim(f.ts):.6f}) vcan0 {f.text()}" for f in self.frames
                if not f.remote]

    def write_scaled(self, path: Path) -> Path:
        path.write_text("\n".join(self.scaled_lines()) + "\n")
        return path

    def messages(self) -> list[Any]:
        return [f.message(1000.0 + self.sim(f.ts)) for f in self.frames if not f.remote]


@dataclass
class Trial:
    """One candidate time scale tried live: the NMPC daemon and the plant for one lap."""

    scale: float
    passed: bool = False
    reason: str = ""
    cycles: int = 0
    misses: int = 0
    plant_late: bool = False
    solver_late: int = 0  # NMPC solves over their budget (as far as the daemon logged yet)
    reached_s: float = 0.0  # simulated seconds of the lap watched
    max_wheel_gap: float = 0.0
    daemon_up_s: float = 0.0
    plant_up_s: float = 0.0
    stopped: dict[str, float] | None = None
    lap: Lap | None = None

    def text(self) -> str:
        head = f"time scale {self.scale:g}: {'PASS' if self.passed else 'FAIL'}"
        body = (f"{self.misses} deadline misses in {self.reached_s:.2f} s (sim) of the lap, "
                f"plant {'LATE' if self.plant_late else 'on time'}, "
                f"{self.solver_late} NMPC solves over budget, longest "
                f"wheel-speed gap {self.max_wheel_gap:.2f} periods; daemon up in "
                f"{self.daemon_up_s:.0f} s, plant in {self.plant_up_s:.0f} s")
        if self.stopped:
            body += (f"; daemon exit line: cycles={self.stopped.get('cycles', 0):.0f} "
                     f"overruns={self.stopped.get('overruns', 0):.0f} "
                     f"solver_failures={self.stopped.get('solver_failures', 0):.0f}")
        return f"{head}: {body}" + (f" ({self.reason})" if self.reason else "")


@dataclass
class Reference:
    """The lockstep runs of the scenario (plant and gateway in one process), analysed."""

    kpis: dict[str, dict[str, float]]
    reduction: dict[str, float]
    active_t: list[float]  # NMPC run: the times of the cycles the gateway was ACTIVE in
    cycles: int
    event: Any
    vp: Any
    cpu_s: float  # CPU time the two runs and their analysis took in this process

    def active_until(self, t: float) -> int:
        return sum(a <= t + 1e-9 for a in self.active_t)


def compute_reference(gate: Callable[[], None] = lambda: None) -> Reference:
    """passive and NMPC lockstep runs of the scenario, analysed with `gateway.analyze` (the
    code behind `quadgw analyze`) over the scenario's event (front axle at the bump).

    `gate()` is called every cycle and every 200 decoded frames; it may block (pause).
    """
    from dataclasses import replace

    import can

    from gateway import kpi
    from gateway.analyze import analyze_trace, decode_frames
    from gateway.config import load_config
    from gateway.demo import scenario_event, vehicle_constants
    from gateway.lockstep import run_lockstep
    from gateway.safety import GwState
    from sim.params import load_params
    from sim.scenario import load_scenario

    def hook(t: float, core: Any, plant: Any) -> None:
        gate()

    def gated(frames: list[can.Message]) -> Iterator[can.Message]:
        for i, msg in enumerate(frames):
            if i % 200 == 0:
                gate()
            yield msg

    cpu0 = time.thread_time()
    cfg, params, scenario = load_config(), load_params(), load_scenario(SCENARIO)
    event, vp = scenario_event(scenario, cfg), vehicle_constants(cfg)
    kpis: dict[str, dict[str, float]] = {}
    active: list[float] = []
    cycles = 0
    for kind in ("passive", "nmpc"):
        run = run_lockstep(replace(cfg, controller=replace(cfg.controller, kind=kind)),
                           scenario, params, seed=0, hook=hook)
        res = analyze_trace(decode_frames(gated(run.frames), f"lockstep-{kind}.log"),
                            event=event, vp=vp)
        kpis[kind] = dict(res.kpis)
        if kind == "nmpc":
            cycles = len(run.records)
            active = [r.t for r in run.records if r.state is GwState.ACTIVE]
    return Reference(kpis, kpi.reduction_pct(kpis["passive"], kpis["nmpc"]), active, cycles,
                     event, vp, time.thread_time() - cpu0)


class ReferenceRun(threading.Thread):
    """`compute_reference` in a thread of the pytest process, running only while allowed.

    The bench allows it while a daemon imports (about a minute in the VM, no daemon loop
    running then) and while `quadgw analyze` runs, and pauses it otherwise, so that the
    lockstep's CPU time never competes with a daemon's loop or a recorded lap.
    """

    def __init__(self) -> None:
        super().__init__(name="lockstep-reference", daemon=True)
        self.allowed = threading.Event()
        self.result: Reference | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.result = compute_reference(self._gate)
        except BaseException as exc:  # handed to the test that needs the result
            self.error = exc

    def _gate(self) -> None:
        self.allowed.wait()

    def get(self) -> Reference:
        """The result (computing the rest now, unpaused)."""
        self.allowed.set()
        self.join()
        if self.error is not None:
            raise BenchError(f"the lockstep reference failed: {self.error!r}") from self.error
        assert self.result is not None
        return self.result

    @contextlib.contextmanager
    def running(self) -> Iterator[None]:
        """Let it run inside the block."""
        self.allowed.set()
        try:
            yield
        finally:
            self.allowed.clear()


def asammdf_hidden(workdir: Path) -> dict[str, str]:
    """The environment for the bench's Python processes: `asammdf` made unimportable.

    python-can imports `can.io.mf4` at import time, and that imports asammdf (pandas,
    numpy) when it is installed: about half a minute of every Python start in the VM. The
    bench's processes write and read candump .log files only, so a stub module that raises
    ImportError stands in for asammdf (python-can then treats MF4 as unavailable).
    QUADGW_VCAN_KEEP_ASAMMDF=1 keeps the real one.
    """
    env = dict(os.environ)
    if os.environ.get("QUADGW_VCAN_KEEP_ASAMMDF") == "1":
        return env
    stub = workdir / "pythonpath"
    stub.mkdir(exist_ok=True)
    (stub / "asammdf.py").write_text(
        'raise ImportError("asammdf hidden in the vcan0 bench (see tests/vcan/conftest.py)")\n')
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(stub), env.get("PYTHONPATH")) if p)
    return env


def write_daemon_configs(workdir: Path) -> None:
    """nmpc.yaml and passive.yaml for the bench's daemons: the packaged defaults, or the
    file named by QUADGW_VCAN_GATEWAY_CONFIG (to try a configuration on vcan0), with
    controller.kind set."""
    import yaml

    base_path = os.environ.get("QUADGW_VCAN_GATEWAY_CONFIG")
    base: dict[str, Any] = {}
    if base_path:
        base = yaml.safe_load(Path(base_path).read_text()) or {}
    for kind in ("nmpc", "passive"):
        cfg = dict(base)
        cfg["controller"] = {**dict(base.get("controller") or {}), "kind": kind}
        origin = base_path or "the packaged defaults"
        (workdir / f"{kind}.yaml").write_text(f"# quadgw run on vcan0 ({kind}): {origin}\n"
                                              + yaml.safe_dump(cfg, sort_keys=False))


def quadgw_command() -> list[str]:
    """The `quadgw` console script of this Python (the venv's), or `python -m gateway.cli`."""
    script = Path(sys.executable).with_name("quadgw")
    return [str(script)] if script.exists() else [sys.executable, "-m", "gateway.cli"]


class BenchError(AssertionError):
    """The bench is not in the state a test needs (a process died, a wait timed out)."""


class VcanBench:
    """candump, the plant and the gateway daemon on vcan0, driven from the pytest process."""

    def __init__(self, workdir: Path, channel: str, config: pytest.Config) -> None:
        from gateway.codec import Codec
        from sim.scenario import load_scenario

        self.dir = workdir
        self.channel = channel
        self.pytest_config = config
        self.forced_scale, self.candidates = _scale_choice(config)
        self.codec = Codec()
        table = self.codec.table
        self.period: float = table.by_name["GW_TorqueCorrection"].period_s
        self.input_timeout: float = table.by_name["WheelSpeeds"].timeout_s
        self.status_period: float = table.by_name["GW_Status"].period_s
        scenario = load_scenario(SCENARIO)
        self.lap_s = scenario.duration_s
        self.record_s = min(RECORD_S, self.lap_s)
        self.route = workdir / "route.csv"
        scenario.route.save(self.route)
        write_daemon_configs(workdir)
        self.scale: float | None = None
        self.trials: list[Trial] = []
        self._reference = ReferenceRun()
        self._reference.start()  # paused until the bench waits for a process to start
        self.env = asammdf_hidden(workdir)
        self.nmpc_lap: Lap | None = None
        self.passive_lap: Lap | None = None
        self.frames: list[BusFrame] = []
        self.corrections: list[Correction] = []
        self.statuses: list[Status] = []
        self.wheels: list[tuple[float, float]] = []  # (ts, front-left wheel speed rad/s)
        self.plant: PlantRun | None = None
        self.daemon: DaemonRun | None = None
        self.daemons: list[DaemonRun] = []
        self.plants: list[PlantRun] = []
        self.notes: list[str] = []
        self._count = 0
        self.quadgw = quadgw_command()
        self.candump = start_process(["candump", "-D", "-L", channel], workdir / "candump.log")
        self.tail = LogTail(self.candump.log_path)
        self._wait_candump_ready()

    def reference(self) -> Reference:
        """The lockstep reference (waits for it; computed while processes start)."""
        ref = self._reference.get()
        if not getattr(self, "_reference_noted", False):
            self._reference_noted = True
            self.note(f"lockstep reference: {ref.cpu_s:.0f} s CPU in the pytest process; "
                      f"reduction rms_acc_error {ref.reduction['rms_acc_error']:.1f} %, vdv "
                      f"{ref.reduction['vdv']:.1f} %")
        return ref

    # --- reporting -----------------------------------------------------------------------
    def note(self, text: str) -> None:
        """A line for the session summary (and the live output)."""
        self.notes.append(text)
        reporter = self.pytest_config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line(f"[vcan bench {time.strftime('%H:%M:%S')}] {text}")
        with (self.dir / "bench-notes.txt").open("a") as fh:
            fh.write(text + "\n")

    # --- reading the bus -----------------------------------------------------------------
    def _wait_candump_ready(self) -> None:
        deadline = time.monotonic() + 30.0
        while True:
            if any(f.extended and f.can_id == PROBE_ID for f in self.poll()):
                return
            if not self.candump.running():
                raise BenchError(f"candump exited: {self.candump.read_log()}")
            if time.monotonic() > deadline:
                raise BenchError("candump did not log its probe frame within 30 s")
            _send_probe(self.channel)
            time.sleep(0.2)

    def poll(self) -> list[BusFrame]:
        """Read what candump logged since the last call; decode the gateway's frames."""
        from gateway.codec import Decoded

        new = self.tail.read()
        for f in new:
            self.frames.append(f)
            if f.extended or f.remote or f.can_id not in (ID_CORRECTION, ID_STATUS, ID_WHEELS):
                continue
            dec = self.codec.decode(f.message())
            if not isinstance(dec, Decoded):
                continue  # e.g. a random cangen frame on one of these ids
            v = dec.values
            if f.can_id == ID_CORRECTION:
                self.corrections.append(Correction(f.ts, v["TorqueCorrection"],
                                                   v["CorrectionActive"] > 0.5))
            elif f.can_id == ID_STATUS:
                self.statuses.append(Status(f.ts, int(v["GatewayState"]), int(v["FaultBits"])))
            else:
                self.wheels.append((f.ts, v["WheelSpeedFL"]))
        return new

    def wall_period(self) -> float:
        """One control period in wall-clock seconds at the bench's time scale."""
        return self.period * self._current_scale()

    def _current_scale(self) -> float:
        if self.scale is not None:
            return self.scale
        if self.daemon is not None:
            return self.daemon.scale
        if self.plant is not None:
            return self.plant.scale
        raise BenchError("no time scale chosen yet")

    def check_alive(self, plant: bool = True, daemon: bool = True) -> None:
        if not self.candump.running():
            raise BenchError(f"candump exited: {self.candump.read_log()[-2000:]}")
        if daemon and self.daemon is not None and not self.daemon.proc.running():
            raise BenchError(f"the daemon {self.daemon.name} exited "
                             f"({self.daemon.proc.proc.returncode}):\n"
                             f"{self.daemon.proc.read_log()[-3000:]}")
        if plant and self.plant is not None and not self.plant.proc.running():
            raise BenchError(f"the plant exited ({self.plant.proc.proc.returncode}):\n"
                             f"{self.plant.proc.read_log()[-3000:]}")

    def wait_for(self, what: str, cond: Callable[[], Any], timeout: float,
                 interval: float = 0.25, plant: bool = True, daemon: bool = True) -> Any:
        """Poll the bus until `cond()` returns something truthy; fail after `timeout` s."""
        deadline = time.monotonic() + timeout
        while True:
            self.poll()
            result = cond()
            if result:
                return result
            self.check_alive(plant, daemon)
            if time.monotonic() > deadline:
                raise BenchError(f"timed out after {timeout:.0f} s waiting for {what}; "
                                 f"{self.describe()}")
            time.sleep(interval)

    def describe(self) -> str:
        """The bench's state in one line (for failure messages)."""
        last_c = self.corrections[-1] if self.corrections else None
        last_s = self.statuses[-1] if self.statuses else None
        return (f"bus: {len(self.frames)} frames, last correction {last_c}, last status "
                f"{last_s}; daemon {self.daemon.name if self.daemon else None}, plant "
                f"{'running' if self.plant and self.plant.proc.running() else 'none'}")

    def since(self, ts: float, can_id: int | None = None) -> list[BusFrame]:
        """Frames on the bus at or after bus time `ts` (optionally of one id)."""
        import bisect

        i = bisect.bisect_left(self.frames, ts, key=lambda f: f.ts)
        out = self.frames[i:]
        return out if can_id is None else [f for f in out if f.can_id == can_id
                                           and not f.extended]

    def corrections_since(self, ts: float) -> list[Correction]:
        import bisect

        return self.corrections[bisect.bisect_left(self.corrections, ts, key=lambda c: c.ts):]

    def statuses_since(self, ts: float) -> list[Status]:
        import bisect

        return self.statuses[bisect.bisect_left(self.statuses, ts, key=lambda s: s.ts):]

    def find_frame(self, frame: BusFrame, after: float, timeout: float = 30.0) -> BusFrame:
        """Wait for `frame` (id and data) on the bus at or after `after`; return it."""
        def seen() -> BusFrame | None:
            for f in self.since(after):
                if (f.can_id, f.extended, f.data) == (frame.can_id, frame.extended, frame.data):
                    return f
            return None

        found: BusFrame = self.wait_for(f"{frame.text()} on the bus", seen, timeout)
        return found

    def last_frame(self, ids: frozenset[int] | set[int], before: float = math.inf
                   ) -> BusFrame | None:
        """The latest standard frame with an id in `ids` before bus time `before`."""
        for f in reversed(self.frames):
            if f.ts < before and not f.extended and f.can_id in ids:
                return f
        return None

    @staticmethod
    def frame(can_id: int, data: bytes) -> BusFrame:
        """A standard data frame to send (its timestamp is set when it is on the bus)."""
        return BusFrame(0.0, can_id, False, data)

    @staticmethod
    def read_frames(path: Path) -> list[BusFrame]:
        """The complete lines of a candump-format file (a daemon's trace, a candump log)."""
        return read_log_frames(path)

    @staticmethod
    def parse_line(line: str) -> BusFrame | None:
        return parse_log_line(line)

    @staticmethod
    def state_name(state: int) -> str:
        return STATE_NAMES.get(state, str(state))

    # --- processes -----------------------------------------------------------------------
    def _name(self, stem: str) -> str:
        self._count += 1
        return f"{self._count:02d}-{stem}"

    def start_daemon(self, kind: str, scale: float, wait: bool = True) -> DaemonRun:
        """`quadgw run` with the `kind` controller at `scale` (the bus must have no gateway)."""
        if self.daemon is not None and self.daemon.proc.running():
            raise BenchError(f"a daemon is already running: {self.daemon.name}")
        name = self._name(f"daemon-{kind}-x{scale:g}")
        trace = self.dir / f"{name}.trace.log"
        argv = [*self.quadgw, "run", "--config", self.dir / f"{kind}.yaml", "--interface",
                "socketcan", "--channel", self.channel, "--route", self.route, "--time-scale",
                f"{scale:g}", "--trace", trace]
        run = DaemonRun(kind, scale, start_process(argv, self.dir / f"{name}.out", env=self.env),
                        trace, time.time())
        self.daemon = run
        self.daemons.append(run)
        if wait:
            self.wait_daemon_started()
        return run

    def wait_daemon_started(self, timeout: float = 600.0) -> DaemonRun:
        run = self.daemon
        assert run is not None
        with self._reference.running():  # while it imports; its loop must not compete
            self.wait_for(f"{run.name} to start", lambda: " quadgw.daemon started " in
                          run.proc.read_log(), timeout, interval=0.2, plant=False)
        run.started = time.time()
        return run

    def stop_daemon(self, sig: int = signal.SIGTERM, timeout: float = 120.0) -> DaemonRun:
        """Signal the daemon, wait for its exit, parse its `stopped` line."""
        run = self.daemon
        if run is None:
            raise BenchError("no daemon to stop")
        run.stop_signal_at = time.time()
        if run.proc.running():
            run.proc.proc.send_signal(sig)
            try:
                run.proc.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                run.proc.stop()
                raise BenchError(f"{run.name} did not exit within {timeout:.0f} s of signal "
                                 f"{sig}") from None
        run.returncode = run.proc.stop()
        run.stopped = log_fields(run.proc.read_log(), " quadgw.daemon stopped ")
        self.daemon = None
        time.sleep(0.5)
        self.poll()
        return run

    def start_plant(self, scale: float, timeout: float = 600.0) -> PlantRun:
        """`quadgw plant --loop` at `scale`; returns once its first frame is on the bus."""
        if self.plant is not None and self.plant.proc.running():
            raise BenchError("a plant is already running")
        name = self._name(f"plant-x{scale:g}")
        argv = [*self.quadgw, "plant", "--scenario", SCENARIO, "--interface", "socketcan",
                "--channel", self.channel, "--time-scale", f"{scale:g}", "--loop"]
        run = PlantRun(scale, start_process(argv, self.dir / f"{name}.out", env=self.env),
                       time.time())
        self.plant = run
        self.plants.append(run)
        first = self.wait_for(f"{name}'s first frame", lambda: next(
            (f for f in self.since(run.launched, ID_WHEELS)), None), timeout, interval=0.5)
        run.first_frame = first.ts
        return run

    def stop_plant(self, sig: int = signal.SIGTERM) -> PlantRun:
        run = self.plant
        if run is None:
            raise BenchError("no plant to stop")
        if run.proc.running():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(run.proc.proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                run.proc.proc.wait(60)
        run.proc.stop()
        run.stopped = log_fields(run.proc.read_log(), " plant stopped ")
        self.plant = None
        return run

    def run_quadgw(self, *args: object, timeout: float = 1200.0
                   ) -> subprocess.CompletedProcess[str]:
        """Run a short `quadgw` command (the lockstep reference may use the CPU meanwhile)."""
        with self._reference.running():
            return subprocess.run([*self.quadgw, *(str(a) for a in args)], capture_output=True,
                                  text=True, timeout=timeout, env=self.env)

    def close(self) -> None:
        for run in (self.daemon, self.plant):
            if run is not None:
                run.proc.stop()
        self.candump.stop()

    # --- laps ----------------------------------------------------------------------------
    def _starts_lap(self, i: int) -> bool:
        """Whether wheel-speed frame i is a lap's first: after a gap (a new plant, a reset
        pause, a link outage) or where the speed drops to standstill (the scenario restarts)."""
        if i == 0:
            return True
        (t_prev, fl_prev), (ts, fl) = self.wheels[i - 1], self.wheels[i]
        return ts - t_prev > 3 * self.period * self._current_scale() or (
            fl_prev > 3.0 and fl < 0.5)

    def lap_start_after(self, after: float) -> float | None:
        """Bus time of the first wheel-speed frame at or after `after` that starts a lap."""
        import bisect

        i = bisect.bisect_left(self.wheels, after, key=lambda w: w[0])
        for j in range(i, len(self.wheels)):
            if self._starts_lap(j):
                return self.wheels[j][0]
        return None

    def lap_start_before(self, ts: float) -> float | None:
        """Bus time of the start of the lap running at bus time `ts` (None if unknown)."""
        import bisect

        i = bisect.bisect_right(self.wheels, ts, key=lambda w: w[0]) - 1
        limit = max(0, i - int(2 * self.lap_s / self.period))
        for j in range(i, limit - 1, -1):
            if self._starts_lap(j):
                return self.wheels[j][0]
        return None

    def record_lap(self, label: str, after: float, plant: bool = True,
                   abort: Callable[[], str | None] | None = None,
                   until_s: float = RECORD_S) -> Lap:
        """Wait for the next lap starting at or after `after`; return its first `until_s`
        simulated seconds. `abort()` is asked every second; a reason string ends the wait
        with a BenchError.
        """
        scale = self._current_scale()
        lap_wall = (self.lap_s + 1.0) * scale
        t0 = self.wait_for(f"the start of a lap ({label})", lambda: self.lap_start_after(after),
                           2 * lap_wall + 120.0, interval=0.5)
        end = t0 + (min(until_s, self.lap_s) + 0.5 * self.period) * scale

        def done() -> bool:
            reason = abort() if abort is not None else None
            if reason:
                raise BenchError(f"lap {label} aborted: {reason}")
            return bool(self.wheels) and self.wheels[-1][0] > end

        self.wait_for(f"the end of the lap ({label})", done, lap_wall + 120.0, interval=1.0,
                      plant=plant)
        begin = t0 - 0.5 * self.period * scale
        frames = [f for f in self.since(begin) if f.ts < end
                  and not (f.extended and f.can_id == PROBE_ID)]
        wheel_ts = [ts for ts, _ in self.wheels if t0 <= ts < end]
        corr = [c for c in self.corrections if begin <= c.ts < end]
        return Lap(label, scale, self.period, t0, frames, wheel_ts, [c.ts for c in corr], corr)

    def lap_misses_so_far(self, t0: float) -> int:
        """Deadline misses (see Lap.misses) from bus time `t0` to now."""
        corr = [c.ts for c in self.corrections_since(t0)]
        wheel = [ts for ts, _ in self.wheels if ts >= t0]
        return Lap("partial", self._current_scale(), self.period, t0, [], wheel, corr,
                   []).misses()

    # --- the time scale ------------------------------------------------------------------
    def calibrate(self) -> float:
        """Choose the time scale (once per session) and record the NMPC lap of the trial.

        For each candidate, smallest first: start the NMPC daemon, then the plant (so the
        plant's first lap runs with the gateway from its start, as in lockstep) and watch
        that lap (its first RECORD_S seconds, the bump included). The candidate passes when
        the plant logged no late step, no NMPC solve overran its budget and at most 1 % of
        the cycles missed their deadline (see Lap.misses). A failing trial is stopped as
        soon as it fails, and its daemon's exact exit counts are kept. The passing trial's
        daemon and plant stay up, its lap is the NMPC lap. A scale given with --time-scale
        is tried alone and used even when its trial fails (that test then fails).
        """
        if self.scale is not None:
            return self.scale
        for i, scale in enumerate(self.candidates):
            trial = Trial(scale)
            self.trials.append(trial)
            try:
                self._trial(trial)
            except BenchError as exc:
                trial.reason = str(exc).splitlines()[0][:300]
            if trial.passed or i == len(self.candidates) - 1:
                self.scale = scale
                self.nmpc_lap = trial.lap
                self.note(trial.text())
                if not trial.passed:
                    self.note(f"no candidate passed; going on at {scale:g}")
                return scale
            if self.daemon is not None:
                trial.stopped = self.stop_daemon().stopped
            if self.plant is not None:
                self.stop_plant()
            self.note(trial.text())
        raise BenchError("no time-scale candidates")

    def _trial(self, trial: Trial) -> None:
        scale = trial.scale
        run = self.start_daemon("nmpc", scale)
        trial.daemon_up_s = run.started - run.launched
        plant = self.start_plant(scale)
        trial.plant_up_s = plant.first_frame - plant.launched
        budget = max(1, int(OVERRUN_LIMIT * RECORD_S / self.period))

        def abort() -> str | None:
            trial.plant_late = plant.late()
            trial.misses = self.lap_misses_so_far(plant.first_frame)
            trial.solver_late = solver_budget_failures(run.proc.read_log())
            trial.reached_s = (self.wheels[-1][0] - plant.first_frame) / scale
            if trial.plant_late:
                return "the plant logged a late step"
            if trial.misses + trial.solver_late > budget:
                return (f"{trial.misses} deadline misses and {trial.solver_late} NMPC solves "
                        f"over budget (limit {budget} together)")
            return None

        lap = self.record_lap(f"nmpc x{scale:g}", plant.first_frame - 1e-3, abort=abort)
        trial.reason = abort() or ""
        trial.lap = lap
        trial.cycles = len(lap.wheel_ts) - 1
        trial.misses = lap.misses()
        trial.max_wheel_gap = lap.max_wheel_gap()
        trial.reached_s = lap.sim(lap.wheel_ts[-1]) if lap.wheel_ts else 0.0
        trial.passed = not trial.reason and (
            trial.misses + trial.solver_late <= OVERRUN_LIMIT * max(trial.cycles, 1))
        if not trial.passed and not trial.reason:
            trial.reason = "too many deadline misses"

    # --- injecting frames ----------------------------------------------------------------
    def cansend(self, frame: BusFrame) -> BusFrame:
        """Send `frame` with cansend; return it as candump logged it (with its bus time)."""
        sent_at = time.time()
        subprocess.run(["cansend", self.channel, frame.text()], check=True, timeout=60,
                       capture_output=True)
        return self.find_frame(frame, sent_at - 0.01)

    def wait_active(self, min_abs: float = 0.0, room_s: float = 1.5,
                    timeout: float | None = None) -> Correction:
        """Wait until the gateway is ACTIVE and correcting (|correction| >= min_abs, the last
        three frames active) with at least `room_s` simulated seconds left in the lap."""
        scale = self._current_scale()
        limit = timeout if timeout is not None else 2 * (self.lap_s + 1.0) * scale + 60.0
        start = time.time()

        def ready() -> Correction | None:
            recent = self.corrections_since(start)
            if len(recent) < 3 or not all(c.active for c in recent[-3:]) or abs(
                    recent[-1].value) < min_abs:
                return None
            lap0 = self.lap_start_before(recent[-1].ts)
            if lap0 is None or (recent[-1].ts - lap0) / scale > self.lap_s - room_s:
                return None
            return recent[-1]

        found: Correction = self.wait_for("an ACTIVE gateway with a correction", ready, limit)
        return found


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
