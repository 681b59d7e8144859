"""Faults on a real vcan0 while the NMPC daemon controls the plant (separate processes).

Malformed frames come from can-utils (`cansend`, `cangen`), the plant is killed and
restarted, the link goes down and up, and the daemon finally gets SIGTERM. Checked from
candump's recording of the bus, the daemon's log, its trace and its exit line:

- the daemon keeps running and counts every bad frame it received: its `bad_frames` and
  `implausible` exit counts equal its own trace's received frames replayed through the same
  receive checks (plausibility included), and every frame others sent on the bus over the
  trace's span is in the trace or among the `rx_dropped` frames the kernel dropped;
- a random flood frame on an unprotected input the control loop reads (wheel speeds,
  suspension travel, the GPS fix: each checked against its own history) never gets through
  the checks, also where the input went stale (its first frame is held until a second
  agrees); the daemon's `unconfirmed` count equals the replay's;
  IMU_Accel, bounded per axis only (and, like VBOX_2 and VBOX_TIME, not read by
  the control loop), passes only random frames inside its bounds;
- a bad frame on an input the comfort function needs is a fault: GW_Status shows FAULT, the
  daemon logs the fault bits, and the correction is zero from the first cycle that starts
  after the frame arrived (that cycle starts at most one scaled period later; only the
  frame of the cycle already under way may still be active); once the inputs have been
  healthy for safety.recovery_s the gateway is ACTIVE and correcting again. An unknown id
  is counted only: it is no input, control goes on;
- the plant killed: stale inputs reported and zero correction within two periods after
  the inputs' timeout (3 periods, from the DBC cycle times); it restarts: recovery;
- the link down and up: the daemon survives, records on in the same trace, resumes;
- SIGTERM: the last correction frame on the bus is zero, the trace holds every frame the
  daemon sent, its last line complete.

The daemon starts before a fresh plant, and the plant is started afresh rather than left to
loop past LATEST_S into its lap, so that every injection meets the gateway at speed (after
the scenario's loop restart it starts from standstill). Times: wall-clock seconds on the
bus (candump); divided by the time scale, simulated time.
"""

from __future__ import annotations

import re
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pytest
from vcan_frames import is_subsequence, softnet_dropped

from gateway.common.codec import Codec, Decoded, FrameError
from gateway.config import load_config
from gateway.plausibility import CHECKED, rx_checker
from gateway.safety import FaultBit

if TYPE_CHECKING:
    from vcan_bench import VcanBench
    from vcan_frames import BusFrame, Correction, DaemonRun, Status

pytestmark = pytest.mark.vcan

FAULT = 3  # GW_Status.GatewayState
ID_VCU, ID_CORRECTION, ID_STATUS, ID_WHEELS = 0x100, 0x120, 0x130, 0x200
NEEDED = {0x100: FaultBit.TORQUE_REQUEST, 0x110: FaultBit.INVERTER, 0x200: FaultBit.WHEEL_SPEED,
          0x210: FaultBit.SUSPENSION, 0x308: FaultBit.GPS, 0x309: FaultBit.GPS}
STALE_PLANT = (FaultBit.WHEEL_SPEED | FaultBit.SUSPENSION | FaultBit.TORQUE_REQUEST
               | FaultBit.INVERTER)
# The fault daemon's loop overruns, as a share of its cycles. The closed-loop laps are held
# to 1 % (test_closed_loop_vcan); this daemon also lives through the cangen flood, the link
# flap and a plant restart, and in the 2-vCPU emulated guest a single solve right after the
# link comes back or the new plant's frames arrive has taken 0.4-0.5 s (4-5 overruns at
# time scale 10). Seen: 0-6 overruns in about 700 cycles.
FAULT_OVERRUN_LIMIT = 0.03
RECOVERY_S = 0.2  # safety.recovery_s (packaged config)
LOG_INTERVAL_S = 5.0  # logging.rate_limit_s: a repeated log line waits this long
FLOOD = 10_000  # random ids, lengths and payloads
FLOOD_PER_ID = 2_000  # random payloads of the right length on each protected and sensor id
FLOOD_REACTION_S = 5.0  # wall s from a flood frame on the bus to the zero correction
LATEST_S = 6.0  # simulated s into a plant's lap after which a test starts a fresh plant
# The unprotected frames the control loop reads (gateway.core: the estimator's wheel speeds
# and suspension travel, the localiser's RTK fix and VBOX_1's satellites). IMU_Accel,
# VBOX_2 and VBOX_TIME are checked too, but only recorded, never read.
READ = ("WheelSpeeds", "SuspensionTravel", "VBOX_1", "VBOX_RTK_LAT", "VBOX_RTK_LON")

_fault_logged: dict[int, float] = {}  # fault bits -> wall time the daemon last logged them
_flapped: list[bool] = []
_flood_sent: list[tuple[int, bytes]] = []  # the cangen flood's frames (test_cangen_flood)


@pytest.fixture(scope="module")
def bench(vcan_bench: VcanBench) -> Iterator[VcanBench]:
    """An NMPC daemon, then a fresh plant: the gateway controlling it."""
    scale = vcan_bench.calibrate()
    if vcan_bench.daemon is not None:
        vcan_bench.stop_daemon()
    if vcan_bench.plant is not None:
        vcan_bench.stop_plant()
    vcan_bench.start_daemon("nmpc", scale)
    vcan_bench.start_plant(scale)
    vcan_bench.wait_active()
    yield vcan_bench


def own(bench: VcanBench, f: BusFrame) -> bool:
    """A frame the daemon sent (python-can marks every frame on vcan0 as local, so the
    trace's R/T flag cannot tell): GW_TorqueCorrection and GW_Status with a good CRC, not
    one of the flood's random frames on those ids."""
    return f.can_id in (ID_CORRECTION, ID_STATUS) and not f.extended and isinstance(
        bench.codec.decode(f.message()), Decoded) and (f.can_id, f.data) not in bench.flood


def ready(bench: VcanBench, need_s: float = 1.0) -> Correction:
    """ACTIVE and correcting, at most LATEST_S - need_s into the plant's lap (a plant whose
    lap is further on is replaced by a fresh one first)."""
    scale = bench._current_scale()
    bench.poll()
    now = bench.wheels[-1][0] if bench.wheels else 0.0
    lap0 = bench.lap_start_before(now)
    if lap0 is None or (now - lap0) / scale > LATEST_S - need_s:
        bench.note(f"a fresh plant ({(now - (lap0 or now)) / scale:.1f} s into its lap)")
        bench.stop_plant()
        bench.start_plant(scale)
    return bench.wait_active(room_s=bench.lap_s - LATEST_S + need_s)


def daemon(bench: VcanBench) -> DaemonRun:
    assert bench.daemon is not None, "no daemon running"
    return bench.daemon


def log_since(bench: VcanBench, offset: int) -> str:
    return daemon(bench).proc.read_log()[offset:]


@dataclass
class Reaction:
    """How the gateway reacted to a bad input that reached the bus at `t_bad`."""

    t_bad: float
    zero: Correction  # the first zero, inactive correction frame after t_bad
    active_after: int  # correction frames after t_bad before it (the cycle under way)
    cycle_start_after: float  # wall s from t_bad to the start of the cycle that zeroed
    fault_status: Status  # the first GW_Status frame showing FAULT after t_bad
    recovered: Correction  # the first active correction frame after the zero one
    log: str  # the daemon's log since the injection

    def text(self, bench: VcanBench) -> str:
        scale, wall_p = bench._current_scale(), bench.wall_period()
        return (f"zero correction {1e3 * (self.zero.ts - self.t_bad) / scale:.1f} ms (sim) "
                f"after it, from the cycle starting {self.cycle_start_after / wall_p:.2f} "
                f"periods after it ({self.active_after} active frame(s) of the cycle under "
                f"way); GW_Status FAULT faults=0x{self.fault_status.faults:X} "
                f"{(self.fault_status.ts - self.t_bad) / scale:.2f} s after; ACTIVE again "
                f"{(self.recovered.ts - self.t_bad) / scale:.2f} s (sim) after")


def react(bench: VcanBench, t_bad: float, log_from: int) -> Reaction:
    """Wait for and measure the reaction to a fault input that reached the bus at `t_bad`."""
    scale, wall_p = bench._current_scale(), bench.wall_period()

    def zero() -> tuple[Correction, int] | None:
        for i, c in enumerate(bench.corrections_since(t_bad)):
            if not c.active and c.value == 0.0:
                return c, i
        return None

    z, active_after = bench.wait_for("a zero correction after the bad input", zero,
                                     20 * wall_p + 30.0)
    # the cycle that sent it started just after the wheel-speed frame before it (the
    # daemon's deadlines follow that frame's phase)
    trigger = bench.last_frame({ID_WHEELS}, before=z.ts)
    cycle_start = trigger.ts if trigger is not None else z.ts
    status: Status = bench.wait_for(
        "a GW_Status frame showing FAULT",
        lambda: next((s for s in bench.statuses_since(t_bad) if s.state == FAULT), None),
        (RECOVERY_S + 3 * bench.status_period) * scale + 30.0)
    recovered: Correction = bench.wait_for(
        "an active correction again",
        lambda: next((c for c in bench.corrections_since(z.ts) if c.active), None),
        (bench.lap_s + 2.0) * scale + 60.0)
    return Reaction(t_bad, z, active_after, cycle_start - t_bad, status, recovered,
                    log_since(bench, log_from))


def check_zero_within_one_period(bench: VcanBench, r: Reaction) -> None:
    wall_p = bench.wall_period()
    assert r.active_after <= 1, r
    assert r.cycle_start_after <= 1.05 * wall_p, r  # 5 % for the phase margin and jitter
    assert r.zero.ts - r.t_bad <= 2.0 * wall_p, r


def _bits(names: str) -> int:
    """A logged `faults bits=NAME|NAME` value as the FaultBit number."""
    return int(sum(FaultBit[n] for n in names.split("|") if n != "NONE"))


def check_fault_and_recovery(bench: VcanBench, r: Reaction, bits: FaultBit, kind: str) -> None:
    scale = bench._current_scale()
    check_zero_within_one_period(bench, r)
    held = [c for c in bench.corrections_since(r.zero.ts) if c.ts < r.recovered.ts]
    assert all(not c.active and c.value == 0.0 for c in held), held[:5]
    assert r.recovered.ts - r.t_bad >= (RECOVERY_S - bench.period) * scale, r
    assert r.fault_status.state == FAULT
    assert r.fault_status.faults & int(bits) == int(bits), r.fault_status  # GW_Status tells why
    logged = [_bits(b) for b in re.findall(r" faults bits=([A-Z0-9_|]+) state=FAULT", r.log)]
    assert any(b & int(bits) == int(bits) for b in logged), (int(bits), r.log[-2000:])
    _fault_logged[int(bits)] = time.time()
    assert f"bad frame kind={kind} " in r.log, r.log[-2000:]


def inject(bench: VcanBench, make: Callable[[], BusFrame], bits: FaultBit = FaultBit.NONE
           ) -> tuple[BusFrame, int]:
    """While the gateway corrects: cansend the frame `make()` builds from the latest bus
    traffic. Returns it as candump logged it (bus time) and the daemon's log offset."""
    wait = LOG_INTERVAL_S + 0.5 - (time.time() - _fault_logged.get(int(bits), 0.0))
    if bits and wait > 0:
        time.sleep(wait)  # the daemon's fault log line for these bits is rate limited
    ready(bench)
    log_from = len(daemon(bench).proc.read_log())
    return bench.cansend(make()), log_from


def latest(bench: VcanBench, can_id: int, back: int = 0) -> BusFrame:
    """The latest frame of `can_id` on the bus, or the one `back` frames before it."""
    frames = bench.since(time.time() - 60 * bench.wall_period() - 5.0, can_id)
    assert len(frames) > back, f"no recent frame 0x{can_id:X}"
    return frames[-1 - back]


def test_bad_crc_on_torque_request(bench: VcanBench) -> None:
    def make() -> BusFrame:
        good = latest(bench, ID_VCU)
        return bench.frame(ID_VCU, bytes([good.data[0] ^ 0x5A]) + good.data[1:])

    sent, log_from = inject(bench, make, FaultBit.E2E | FaultBit.TORQUE_REQUEST)
    r = react(bench, sent.ts, log_from)
    bench.note(f"bad CRC on 0x100 ({sent.text()}): {r.text(bench)}")
    check_fault_and_recovery(bench, r, FaultBit.E2E | FaultBit.TORQUE_REQUEST, "bad_crc")


def test_wrong_dlc_on_wheel_speeds(bench: VcanBench) -> None:
    bits = FaultBit.BAD_FRAME | FaultBit.WHEEL_SPEED
    sent, log_from = inject(bench, lambda: bench.frame(ID_WHEELS, latest(bench, ID_WHEELS)
                                                       .data[:5]), bits)
    r = react(bench, sent.ts, log_from)
    bench.note(f"wrong DLC 5 on 0x200 ({sent.text()}): {r.text(bench)}")
    check_fault_and_recovery(bench, r, bits, "wrong_dlc")


def test_unknown_id_is_counted_and_control_goes_on(bench: VcanBench) -> None:
    sent, log_from = inject(bench, lambda: bench.frame(0x7A5, bytes.fromhex("DEADBEEF")))
    wall_p = bench.wall_period()
    end = sent.ts + 20 * wall_p
    bench.wait_for("20 periods after the frame",
                   lambda: bool(bench.corrections) and bench.corrections[-1].ts > end,
                   40 * wall_p + 30.0)
    after = [c for c in bench.corrections_since(sent.ts) if c.ts <= end]
    log = log_since(bench, log_from)
    bench.note(f"unknown id 0x7A5 ({sent.text()}): counted and logged, "
               f"{sum(c.active for c in after)}/{len(after)} correction frames active in the "
               f"20 periods after it")
    assert "bad frame kind=unknown_id id=0x7A5" in log, log[-2000:]
    assert after and all(c.active for c in after), after
    assert not [s for s in bench.statuses_since(sent.ts) if s.ts <= end and s.state == FAULT]


def test_replayed_torque_request(bench: VcanBench) -> None:
    """A genuine VCU frame from five counter steps ago, sent again: the CRC is right, the
    alive counter jumps back (and the next genuine frame's jumps forward)."""
    bits = FaultBit.E2E | FaultBit.TORQUE_REQUEST
    old: list[BusFrame] = []

    def make() -> BusFrame:
        old.append(latest(bench, ID_VCU, back=5))
        return bench.frame(ID_VCU, old[-1].data)

    sent, log_from = inject(bench, make, bits)
    r = react(bench, sent.ts, log_from)
    bench.note(f"replayed 0x100 ({sent.text()}, alive counter {old[-1].data[1] & 0x0F}, "
               f"first sent {(sent.ts - old[-1].ts) / bench._current_scale():.2f} s (sim) "
               f"earlier): {r.text(bench)}")
    check_fault_and_recovery(bench, r, bits, "counter_jumped")


def parse_cangen(out: str) -> list[tuple[int, bytes]]:
    """The frames `cangen -v` printed (`  vcan0  123#11.22.33`)."""
    frames = []
    for line in out.splitlines():
        m = re.search(r"\b([0-9A-F]{3})#([0-9A-F.]*)\s*$", line)
        if m:
            frames.append((int(m[1], 16), bytes.fromhex(m[2].replace(".", ""))))
    return frames


def _cangen(channel: str, n: int, *spec: str) -> list[tuple[int, bytes]]:
    res = subprocess.run(["cangen", channel, "-g", "1", "-n", str(n), *spec, "-D", "r", "-v"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    sent = parse_cangen(res.stdout)
    assert len(sent) == n, res.stdout[:500]
    return sent


def test_cangen_flood(bench: VcanBench) -> None:
    """10,000 frames of random ids, lengths and payloads, then 2,000 random payloads on
    each protected and each unprotected sensor id, one a millisecond."""
    ready(bench)
    log_from = len(daemon(bench).proc.read_log())
    t0 = time.time()
    sent = _cangen(bench.channel, FLOOD, "-I", "r", "-L", "r")
    ids = [s for s in bench.codec.table if s.protected or s.name in CHECKED]
    for spec in ids:
        sent += _cangen(bench.channel, FLOOD_PER_ID, "-I", f"{spec.frame_id:03X}",
                        "-L", str(spec.dlc))
    total = FLOOD + FLOOD_PER_ID * len(ids)
    wanted = Counter(sent)
    _flood_sent[:] = sent
    bench.flood.update(sent)  # before candump's log of it is read

    def flood() -> list[BusFrame] | None:
        seen = [f for f in bench.since(t0 - 0.01) if (f.can_id, f.data) in wanted]
        return seen if len(seen) >= total else None

    frames: list[BusFrame] = bench.wait_for("the flood in candump's log", flood, 120.0)
    bad = [f for f in frames if not isinstance(bench.codec.decode(f.message()), Decoded)]
    faulting = [f for f in bad if f.can_id in NEEDED]
    granted = re.findall(r" started .*rx_buffer_bytes=(\w+)", daemon(bench).proc.read_log())
    text = (f"cangen flood: {len(frames)} frames in {frames[-1].ts - frames[0].ts:.2f} s, "
            f"{len(bad)} bad by the receive checks, {len(faulting)} on needed inputs "
            f"(receive queue {granted[-1] if granted else '?'} bytes)")
    if faulting:
        r = react(bench, faulting[0].ts, log_from)
        bench.note(f"{text}; from the first of those: {r.text(bench)}")
        # the flood comes faster than the daemon reads in the guest, so a frame waits in
        # the receive queue before the checks see it: the correction is zero and not
        # active from the cycle after the daemon read it, which is later than one period
        # after it was on the bus (the single-fault tests above hold that bound)
        assert not r.zero.active and r.zero.value == 0.0, r
        assert r.zero.ts - r.t_bad <= FLOOD_REACTION_S, r
        bits = [_bits(b) for b in re.findall(r" faults bits=([A-Z0-9_|]+) ", r.log)]
        assert any(b & int(NEEDED[faulting[0].can_id]) for b in bits), r.log[-2000:]
    else:
        bench.note(f"{text}: no fault expected from it")
    # a frame the kernel dropped never reaches the checks; it is counted (rx_dropped, and
    # the SIGTERM test accounts for every frame on the bus)
    log = log_since(bench, log_from)
    overflows = len(re.findall("receive queue overflow", log))
    bench.note(f"cangen flood: {total} frames; receive queue overflow lines logged: {overflows}")
    bench.check_alive()
    ready(bench)  # and it goes on controlling


def _ip_link(channel: str, state: str) -> None:
    res = subprocess.run(["ip", "link", "set", channel, state], capture_output=True,
                         text=True, timeout=60)
    if res.returncode != 0:
        if re.search(r"not permitted|permission denied", res.stderr, re.I):
            pytest.skip(f"`ip link set {channel} {state}` not permitted here: {res.stderr}")
        pytest.fail(f"`ip link set {channel} {state}` failed: {res.stderr}")


def test_link_down_and_up(bench: VcanBench) -> None:
    scale, wall_p = bench._current_scale(), bench.wall_period()
    ready(bench, need_s=1.5)
    run = daemon(bench)
    log_from = len(run.proc.read_log())
    hold = max(2.0, 20 * wall_p)
    t_down = time.time()
    try:
        _ip_link(bench.channel, "down")
        _flapped.append(True)
        time.sleep(hold)
    finally:
        subprocess.run(["ip", "link", "set", bench.channel, "up"], capture_output=True,
                       timeout=60)
    t_up = time.time()
    first: Correction = bench.wait_for("a correction frame after the link came back",
                                       lambda: next(iter(bench.corrections_since(t_up)), None),
                                       60.0)
    back = bench.wait_active()
    faults = [s for s in bench.statuses_since(t_up) if s.ts <= back.ts and s.state == FAULT]
    log = log_since(bench, log_from)
    time.sleep(2.5)  # the trace file is flushed once a second
    trace = bench.read_frames(run.trace)
    n_before = sum(f.ts < t_down for f in trace)
    n_rx = sum(f.ts > t_up and not own(bench, f) for f in trace)
    n_tx = sum(f.ts > t_up and own(bench, f) for f in trace)
    bench.note(f"link down for {hold:.1f} s: daemon, plant and candump ran on; the first "
               f"correction after it {'active' if first.active else 'zero'}, "
               f"{len(faults)} FAULT status frame(s), ACTIVE again "
               f"{(back.ts - t_up) / scale:.2f} s (sim) after the link came back; the trace "
               f"went on in the same file ({n_before} frames before, {n_rx} received and "
               f"{n_tx} sent after)")
    assert "send failed" in log, log[-2000:]
    assert not first.active and first.value == 0.0, first
    assert faults, "no FAULT status after the outage"
    assert n_before and n_rx and n_tx, "the trace did not go on after the outage"
    assert bench.candump.running() and bench.since(t_up)


def test_plant_killed_and_restarted(bench: VcanBench) -> None:
    scale, wall_p = bench._current_scale(), bench.wall_period()
    ready(bench)
    log_from = len(daemon(bench).proc.read_log())
    bench.stop_plant(signal.SIGKILL)
    time.sleep(2.0 + 10 * wall_p)
    bench.poll()
    last = bench.last_frame(set(NEEDED))
    assert last is not None
    z: Correction = bench.wait_for("a zero correction after the plant died", lambda: next(
        (c for c in bench.corrections_since(last.ts) if not c.active and c.value == 0.0), None),
        30.0, plant=False)
    before = [c for c in bench.corrections_since(last.ts) if c.ts < z.ts]
    status: Status = bench.wait_for("GW_Status reporting stale inputs", lambda: next(
        (s for s in bench.statuses_since(last.ts) if s.state == FAULT
         and s.faults & int(STALE_PLANT) == int(STALE_PLANT)), None),
        (bench.input_timeout + 3 * bench.status_period) * scale + 30.0, plant=False)
    late = (z.ts - last.ts - bench.input_timeout * scale) / wall_p
    bench.note(f"plant killed: zero correction {1e3 * (z.ts - last.ts) / scale:.0f} ms (sim) "
               f"after its last frame, {late:.2f} periods after the inputs' "
               f"{1e3 * bench.input_timeout:.0f} ms timeout ({len(before)} frame(s) before it "
               f"on the still fresh inputs); GW_Status FAULT faults=0x{status.faults:X} "
               f"{(status.ts - last.ts) / scale:.2f} s after")
    assert late <= 2.0, (z, last)
    assert all(not c.active and c.value == 0.0 for c in bench.corrections_since(z.ts))
    assert re.search(r" faults bits=[A-Z0-9_|]+ state=FAULT", log_since(bench, log_from))
    bench.check_alive(plant=False)
    restarted = bench.start_plant(scale)
    back = bench.wait_active()
    states = [s.state for s in bench.statuses_since(restarted.first_frame) if s.ts <= back.ts]
    states = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    bench.note(f"plant restarted (first frame {restarted.first_frame - restarted.launched:.0f} "
               f"s after its start): ACTIVE and correcting "
               f"{(back.ts - restarted.first_frame) / scale:.2f} s (sim) after its first "
               f"frame; GW_Status on the way: {[bench.state_name(s) for s in states]}")
    assert states and states[0] in (1, 3), states  # still FAULT or STANDBY, not ACTIVE at once


def test_sigterm_zero_last_frame_and_complete_trace(bench: VcanBench) -> None:
    scale = bench._current_scale()
    ready(bench)
    run = bench.stop_daemon(signal.SIGTERM)
    stopped = run.stopped
    assert run.returncode == 0, run.proc.read_log()[-3000:]
    assert stopped is not None, run.proc.read_log()[-3000:]
    time.sleep(2.0)
    bench.poll()
    # on the bus: the daemon's last correction frame is a zero one, after active ones
    mine = [c for c in bench.corrections_since(run.launched)]
    assert len(mine) >= 2
    assert not mine[-1].active and mine[-1].value == 0.0, mine[-3:]
    assert mine[-2].active, mine[-3:]
    # the trace: complete lines only, every frame the daemon sent, the zero frame last
    text = run.trace.read_text()
    lines = text.splitlines()
    frames = [bench.parse_line(ln) for ln in lines]
    assert text.endswith("\n") and all(frames), [ln for ln in lines if not bench.parse_line(ln)]
    trace = [f for f in frames if f is not None]
    sent = [f for f in trace if own(bench, f)]
    cycles, tx_errors = int(stopped["cycles"]), int(stopped["tx_errors"])
    assert len(sent) == cycles + cycles // 10 + 1 - tx_errors, (len(sent), stopped)
    last = bench.codec.decode(sent[-1].message())
    assert isinstance(last, Decoded) and last.name == "GW_TorqueCorrection", last
    assert last.values["TorqueCorrection"] == 0.0 and last.values["CorrectionActive"] == 0.0
    # ... and on the bus, but for frames the kernel dropped from its input backlog (on vcan
    # a sent frame reaches the other sockets only through it: see `softnet_dropped`)
    on_bus = [f.data for f in bench.since(run.launched, ID_CORRECTION) if own(bench, f)]
    in_trace = [f.data for f in sent if f.can_id == ID_CORRECTION]
    lost = softnet_dropped() - run.softnet_dropped0
    why = (len(in_trace), len(on_bus), lost, bench.tail.drops[-1:])
    if lost == 0:
        assert in_trace == on_bus, why
    else:
        assert len(in_trace) - len(on_bus) <= lost and is_subsequence(on_bus, in_trace), why
        bench.note(f"SIGTERM: {len(in_trace) - len(on_bus)} of the daemon's {len(in_trace)} "
                   f"correction frames not delivered on vcan0; the kernel's input backlog "
                   f"dropped {lost} packets meanwhile")
    # what it received: every frame of its last seconds on the bus is in the trace
    t_sig = run.stop_signal_at
    window = [f for f in bench.since(t_sig - 3.0) if f.ts < t_sig - 0.5
              and f.can_id not in (ID_CORRECTION, ID_STATUS)]
    got = Counter((f.can_id, f.data) for f in trace if not own(bench, f) and t_sig - 4.0 <= f.ts)
    missing = Counter((f.can_id, f.data) for f in window) - got
    assert window and not missing, missing
    # over the trace's whole span: every frame others sent on the bus is in the trace or
    # among the frames the kernel dropped (rx_dropped)
    received = [f for f in trace if not own(bench, f)]
    on_bus = [f for f in bench.since(received[0].ts - 1e-3) if f.ts <= received[-1].ts + 1e-3
              and not own(bench, f)]
    unseen = Counter((f.can_id, f.data) for f in on_bus) - Counter(
        (f.can_id, f.data) for f in received)
    assert sum(unseen.values()) == stopped.get("rx_dropped"), (sum(unseen.values()), stopped)
    # counted: its received frames replayed through the same receive checks (plausibility
    # included); which of the flood's frames got through them
    cfg = load_config()
    checker = rx_checker(cfg, Codec())
    passed: list[Decoded] = []
    for f in received:
        res = checker.check(f.message(), f.ts / scale)
        if isinstance(res, Decoded) and (f.can_id, f.data) in bench.flood:
            passed.append(res)
    replay = checker.stats.bad_total
    implausible = checker.stats.bad[FrameError.IMPLAUSIBLE]
    flood_ids = Counter(fid for fid, _ in _flood_sent)
    bench.note(f"SIGTERM: trace replayed: {len(received)} received frames, "
               f"{sum(unseen.values())} on the bus not in the trace (rx_dropped "
               f"{stopped.get('rx_dropped', -1):.0f}); implausible {implausible} (daemon: "
               f"{stopped.get('implausible', -1):.0f}); flood frames that passed every check: "
               f"{dict(Counter(d.name for d in passed))} of "
               f"{ {s.name: flood_ids[s.frame_id] for s in bench.codec.table} }")
    # the unprotected inputs the control loop reads, each checked against its history: at
    # most a rare random frame gets through, one that happens to lie within a period's
    # largest change of the frame before on every signal (about 1e-5 of the random
    # WheelSpeeds frames: four wheels, each within +-10 rad/s of 327; README, "Plausibility
    # of the unprotected sensor frames"), also where the kernel dropped the plant's frames
    # under the flood and the input went stale (the first frame after that is held until
    # the next agrees with it). Observed: one frame in two of four fresh-clone runs, none
    # in the others, about 0.5 a run; the bound of 4 is what such a rate (Poisson) exceeds
    # by chance about once in 6,000 runs, where a bound of 2 would fail one run in 70.
    assert set(READ) <= set(CHECKED)
    read = [(d.name, d.values) for d in passed if d.name in READ]
    n_read = sum(flood_ids[s.frame_id] for s in bench.codec.table if s.name in READ)
    bench.note(f"SIGTERM: {len(read)} of the flood's {n_read} random frames on the read "
               f"inputs passed; {checker.stats.unconfirmed} frames held unconfirmed (daemon: "
               f"{stopped.get('unconfirmed', -1):.0f})")
    assert len(read) <= 4, (len(read), n_read, read[:5])
    # A frame is held when its input went stale, a comparison of its time with the last
    # one's against the timeout: the daemon times frames by its receive time less their
    # wait in the queue, the replay by the trace's stamps. Where the flood makes the kernel
    # drop frames, gaps of a whole number of periods land on a timeout exactly and the two
    # clocks can decide one such frame differently (372 against 371 in one run with
    # rx_dropped 3760); beyond a handful that is a fault.
    slack = 2 + int(0.01 * checker.stats.unconfirmed)
    assert abs(stopped["unconfirmed"] - checker.stats.unconfirmed) <= slack, stopped
    # IMU_Accel (bounds per axis only; the control loop does not read it): inside them
    p = cfg.plausibility
    assert all(abs(d.values["AccelLongitudinal"]) <= p.imu_longitudinal_max_m_s2
               and abs(d.values["AccelLateral"]) <= p.imu_lateral_max_m_s2
               and abs(d.values["AccelVertical"] - 9.81) <= p.imu_vertical_max_m_s2
               for d in passed if d.name == "IMU_Accel")
    kinds = ", ".join(f"{k.value} {n}" for k, n in checker.stats.bad.items() if n)
    pct = 100.0 * stopped["overruns"] / max(stopped["cycles"], 1)
    bench.note(f"SIGTERM: exit {run.returncode}; the last correction frame on the bus zero, "
               f"after an active one; trace of {len(lines)} complete lines, the {len(sent)} "
               f"frames it sent = cycles + status frames + the final zero - tx_errors; "
               f"bad_frames={stopped['bad_frames']:.0f} (its trace replayed: {replay}: "
               f"{kinds})")
    bench.note(f"{run.name} exit line: cycles={cycles} overruns={stopped['overruns']:.0f} "
               f"({pct:.2f} %) skipped={stopped['skipped']:.0f} "
               f"fault_cycles={stopped['fault_cycles']:.0f} "
               f"solver_failures={stopped['solver_failures']:.0f} tx_errors={tx_errors} "
               f"rx_dropped={stopped.get('rx_dropped', -1):.0f} "
               f"gc_pauses={stopped.get('gc_pauses', -1):.0f} "
               f"gc_max_ms={stopped.get('gc_max_ms', -1):.1f}")
    assert stopped["bad_frames"] == replay, (stopped, kinds)
    assert stopped["implausible"] == implausible, (stopped, kinds)
    assert stopped["overruns"] <= FAULT_OVERRUN_LIMIT * stopped["cycles"], stopped
    if _flapped:
        assert tx_errors > 0, stopped
