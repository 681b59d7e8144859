"""The vcan0 bench's vocabulary: candump lines, frames, laps, trials, bench constants.

Shared by the tier's fixtures (conftest.py), the bench (vcan_bench.py) and the tests.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vcan_procs import BackgroundProcess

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


DEFAULT_SCALES = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)
OVERRUN_LIMIT = 0.01  # overruns (and deadline misses) allowed, as a share of cycles
SCENARIO = "zebra-bump"
# A lap is recorded for this long (simulated s): zebra-bump's KPI window (1 m before the
# front axle meets the bump to 3 m after the rear axle leaves it) ends at about 6.2 s.
RECORD_S = 7.0
# The daemons' cycle starts this long (scaled ms) after the wheel-speed frame. The plant
# sends a period's frames as one burst (by id: VCU, INV, wheel speeds, suspension, IMU,
# then the five VBOX frames every fifth period), and in the VM the daemon takes in the rest
# of it after the wheel speeds in up to ~25 ms wall; the packaged 0.5 ms (10 ms wall at
# time scale 20) then often starts the cycle with the previous period's suspension travel
# or GPS fix, which lockstep never does (see README: the NMPC's advantage then varied
# between 7 % and 29 % from run to run). 2 ms (40 ms wall at 20) takes the whole burst in.
PHASE_MARGIN_MS = 2.0
PLANT_IDS = frozenset({0x100, 0x110, 0x200, 0x210, 0x220, 0x301, 0x302, 0x308, 0x309, 0x30A})
GW_IDS = frozenset({0x120, 0x130})
ID_CORRECTION, ID_STATUS, ID_WHEELS, ID_VCU = 0x120, 0x130, 0x200, 0x100
STATE_NAMES = {0: "INIT", 1: "STANDBY", 2: "ACTIVE", 3: "FAULT"}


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
        self.drops: list[str] = []  # candump -d: `DROPCOUNT: dropped N CAN frames ...`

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
            line = raw.decode(errors="replace")
            frame = parse_log_line(line)
            if frame is not None:
                frames.append(frame)
            elif line.startswith("DROPCOUNT"):
                self.drops.append(line)
        return frames


def read_log_frames(path: Path) -> list[BusFrame]:
    """Every complete line of a candump-format file (a partial last line is left out)."""
    return LogTail(path).read()


def softnet_dropped(path: Path = Path("/proc/net/softnet_stat")) -> int:
    """Packets the kernel dropped from its per-CPU input backlogs (the second column of
    softnet_stat, summed over the CPUs; 0 where the file cannot be read).

    On vcan a frame a socket sends reaches the other sockets only through that backlog
    (the loopback copy is queued with netif_rx, whose result the send ignores): under a
    flood the backlog can overflow, and a frame the sender's send() accepted then reaches
    no socket, candump's included, with no drop count on any socket. On a real CAN
    controller the frame would be on the wire."""
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return 0
    return sum(int(line.split()[1], 16) for line in lines if len(line.split()) > 1)


def is_subsequence(part: list[Any], whole: list[Any]) -> bool:
    """Every item of `part` in `whole`, in the same order."""
    it = iter(whole)
    return all(any(x == y for y in it) for x in part)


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
    solve_ms: float = 0.0  # SolverTime: the NMPC solve of the cycle before it, wall ms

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
    softnet_dropped0: int = 0  # `softnet_dropped()` at launch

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
    vcu_ts: list[float] = field(default_factory=list)  # the plant's first frame of a step

    def sim(self, ts: float) -> float:
        """Simulated seconds since the lap's start."""
        return (ts - self.t0) / self.scale

    def step_grid(self) -> tuple[float, float]:
        """(bus time of a plant step, wall period): the plant's steps run on that grid.

        The plant's step k starts at its deadline start + k * period * scale: it drains its
        receive queue (the correction the inverter uses for that step), integrates, then
        sends the period's burst, VCU frame first. The burst comes at least the step's
        compute time after the deadline and later when the plant is slow, never earlier,
        so the lower envelope of the VCU frames' arrival is the grid (the compute time of
        the fastest step after it, a fraction of a millisecond, is the error).
        """
        ts = self.vcu_ts or self.wheel_ts
        p = self.period * self.scale
        base = ts[0]
        return base + min(t - base - round((t - base) / p) * p for t in ts), p

    def leads(self) -> list[float]:
        """Per wheel-speed period, how long (wall s) before the plant's next step the
        period's correction frame arrived (negative: it missed that step; -inf: none)."""
        import bisect

        if not self.wheel_ts:
            return []
        g0, p = self.step_grid()
        out = []
        for a, b in zip(self.wheel_ts, self.wheel_ts[1:], strict=False):
            nxt = g0 + (math.floor((a - g0) / p + 1e-6) + 1) * p
            i = bisect.bisect_right(self.correction_ts, a)
            out.append(nxt - self.correction_ts[i] if i < len(self.correction_ts)
                       and self.correction_ts[i] < b else -math.inf)
        return out

    def misses(self) -> int:
        """Wheel-speed periods whose GW_TorqueCorrection frame did not reach the plant's
        next step (see `leads`).

        The daemon places its deadlines just after the wheel-speed frame; the correction
        it computes must be on the bus before the plant's next step drains its queue, as
        in lockstep, or the inverter applies it one step late (10 ms more delay: the
        packaged NMPC's rms_acc_error reduction falls from 36 % to 4 % on zebra-bump, see
        `quadgw sweep --param pure_delay`). A period without a frame, or with one that came
        after the next step started, is a missed deadline.
        """
        return sum(1 for lead in self.leads() if lead < 0.0)

    def lead_text(self) -> str:
        """The corrections' lead on the plant's next step, in simulated ms."""
        leads = sorted(x / self.scale * 1e3 for x in self.leads() if x > -math.inf)
        if not leads:
            return "no correction frames"
        return (f"correction frames {leads[len(leads) // 2]:.1f} ms (sim) before the "
                f"plant's next step in the median, {leads[0]:.1f} ms at the least")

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
    solve_ms: list[float] = field(default_factory=list)  # from GW_Status (every 10th cycle)
    budget_ms: float = 0.0  # the NMPC's solve budget at this scale, wall ms

    def lost_cycles(self, recovery_cycles: int) -> int:
        """Cycles the deadlines cost: one per miss; a late solve is a fault, which holds
        the gateway out of ACTIVE for safety.recovery_s (`recovery_cycles`) as well."""
        return self.misses + self.solver_late * (1 + recovery_cycles)

    def text(self) -> str:
        head = f"time scale {self.scale:g}: {'PASS' if self.passed else 'FAIL'}"
        body = (f"{self.misses} deadline misses in {self.reached_s:.2f} s (sim) of the lap, "
                f"plant {'LATE' if self.plant_late else 'on time'}, "
                f"{self.solver_late} NMPC solves over budget, longest "
                f"wheel-speed gap {self.max_wheel_gap:.2f} periods; daemon up in "
                f"{self.daemon_up_s:.0f} s, plant in {self.plant_up_s:.0f} s")
        if self.solve_ms:
            ms = sorted(self.solve_ms)
            body += (f"; NMPC solve in GW_Status median {ms[len(ms) // 2]:.1f} ms, max "
                     f"{ms[-1]:.1f} ms (budget {self.budget_ms:g} ms, {len(ms)} samples)")
        if self.stopped:
            body += (f"; daemon exit line: cycles={self.stopped.get('cycles', 0):.0f} "
                     f"overruns={self.stopped.get('overruns', 0):.0f} "
                     f"solver_failures={self.stopped.get('solver_failures', 0):.0f}")
        return f"{head}: {body}" + (f" ({self.reason})" if self.reason else "")


def send_probe(channel: str) -> None:
    import can

    with can.Bus(interface="socketcan", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=True, data=PROBE_DATA))


def await_probe(proc: BackgroundProcess, logged: Callable[[], bool], channel: str,
                timeout: float, interval: float) -> str | None:
    """Send the probe frame until `logged()` says candump (`proc`) recorded it.

    None once it has; otherwise why not (candump exited, or `timeout` s passed)."""
    deadline = time.monotonic() + timeout
    while not logged():
        if not proc.running():
            return f"candump exited ({proc.proc.returncode})"
        if time.monotonic() > deadline:
            return f"candump did not log its probe frame within {timeout:g} s"
        send_probe(channel)
        time.sleep(interval)
    return None


class BenchError(AssertionError):
    """The bench is not in the state a test needs (a process died, a wait timed out)."""
