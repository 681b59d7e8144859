"""The closed-loop bench on vcan0: candump, `quadgw plant` and `quadgw run` as processes.

See tests/vcan/README.md ("The closed-loop bench").
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from vcan_frames import (
    ID_CORRECTION,
    ID_STATUS,
    ID_VCU,
    ID_WHEELS,
    OVERRUN_LIMIT,
    PROBE_ID,
    RECORD_S,
    SCENARIO,
    STATE_NAMES,
    BenchError,
    BusFrame,
    Correction,
    DaemonRun,
    Lap,
    LogTail,
    PlantRun,
    Status,
    Trial,
    await_probe,
    log_fields,
    parse_log_line,
    read_log_frames,
    softnet_dropped,
    solver_budget_failures,
)
from vcan_procs import (
    quadgw_command,
    scale_choice,
    start_process,
    write_daemon_configs,
)
from vcan_reference import Reference, ReferenceRun, measure_cycle_ms

# A candidate is not tried when the gateway's cycle, timed in this process, fills more
# than this share of its period: the daemon shares the two vCPUs with the plant, its
# receive thread and candump, and under emulation the trials whose period was under five
# such cycles failed in every recorded run but the oldest two (tests/vcan/README.md).
SCREEN_SHARE = 0.2
CANDUMP_RCVBUF = 32 << 20  # bytes asked for candump's queue (root: SO_RCVBUFFORCE)


class VcanBench:
    """candump, the plant and the gateway daemon on vcan0, driven from the pytest process."""

    def __init__(self, workdir: Path, channel: str, config: pytest.Config) -> None:
        from gateway.common.codec import Codec
        from sim.scenario import load_scenario

        self.dir = workdir
        self.channel = channel
        self.pytest_config = config
        self.forced_scale, self.candidates = scale_choice(config)
        self.codec = Codec()
        table = self.codec.table
        self.period: float = table.by_name["GW_TorqueCorrection"].period_s
        self.input_timeout: float = table.by_name["WheelSpeeds"].timeout_s
        self.status_period: float = table.by_name["GW_Status"].period_s
        scenario = load_scenario(SCENARIO)
        from gateway.config import load_config

        self.recovery_cycles = round(load_config().safety.recovery_s / self.period)
        self.lap_s = scenario.duration_s
        self.record_s = min(RECORD_S, self.lap_s)
        self.route = workdir / "route.csv"
        scenario.route.save(self.route)
        write_daemon_configs(workdir)
        self.scale: float | None = None
        self.trials: list[Trial] = []
        self._reference = ReferenceRun()
        self._reference.start()  # paused until the bench waits for a process to start
        self.nmpc_lap: Lap | None = None
        self.passive_lap: Lap | None = None
        self.frames: list[BusFrame] = []
        self.corrections: list[Correction] = []
        self.statuses: list[Status] = []
        self.wheels: list[tuple[float, float]] = []  # (ts, front-left wheel speed rad/s)
        # (id, data) of the frames a test flooded the bus with: kept in `frames`, never
        # taken for the plant's wheel speeds or the gateway's corrections and statuses
        self.flood: set[tuple[int, bytes]] = set()
        self.plant: PlantRun | None = None
        self.daemon: DaemonRun | None = None
        self.daemons: list[DaemonRun] = []
        self.plants: list[PlantRun] = []
        self.notes: list[str] = []
        self._count = 0
        self.quadgw = quadgw_command()
        # The recording is the reference of the tests: a queue that holds the cangen flood
        # (candump's default one overflowed in the guest while it wrote), and -d: a drop is
        # reported in its log, and the bench fails on it (check_alive)
        self.candump = start_process(["candump", "-D", "-d", "-r", str(CANDUMP_RCVBUF), "-L",
                                      channel], workdir / "candump.log")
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
        why = await_probe(self.candump, lambda: any(
            f.extended and f.can_id == PROBE_ID for f in self.poll()), self.channel, 30.0, 0.2)
        if why:
            raise BenchError(f"{why}: {self.candump.read_log()}")

    def poll(self) -> list[BusFrame]:
        """Read what candump logged since the last call; decode the gateway's frames."""
        from gateway.common.codec import Decoded

        new = self.tail.read()
        for f in new:
            self.frames.append(f)
            if f.extended or f.remote or f.can_id not in (ID_CORRECTION, ID_STATUS, ID_WHEELS) \
                    or (f.can_id, f.data) in self.flood:
                continue
            dec = self.codec.decode(f.message())
            if not isinstance(dec, Decoded):
                continue  # e.g. a random cangen frame on one of these ids
            v = dec.values
            if f.can_id == ID_CORRECTION:
                self.corrections.append(Correction(f.ts, v["TorqueCorrection"],
                                                   v["CorrectionActive"] > 0.5))
            elif f.can_id == ID_STATUS:
                self.statuses.append(Status(f.ts, int(v["GatewayState"]), int(v["FaultBits"]),
                                            float(v["SolverTime"])))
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
        if self.tail.drops:
            raise BenchError(f"candump dropped frames, the recording of the bus is incomplete: "
                             f"{self.tail.drops[-1]}")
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
        run = DaemonRun(kind, scale, start_process(argv, self.dir / f"{name}.out"),
                        trace, time.time(), softnet_dropped0=softnet_dropped())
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
        run = PlantRun(scale, start_process(argv, self.dir / f"{name}.out"),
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
                                  text=True, timeout=timeout)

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
        vcu = [f.ts for f in frames if f.can_id == ID_VCU and not f.extended]
        return Lap(label, scale, self.period, t0, frames, wheel_ts, [c.ts for c in corr], corr,
                   vcu)

    def lap_so_far(self, t0: float) -> Lap:
        """The lap from bus time `t0` to now, as far as its wheel-speed, correction and
        torque-request frames go (for `Lap.misses` and `Lap.max_wheel_gap`)."""
        corr = [c.ts for c in self.corrections_since(t0)]
        wheel = [ts for ts, _ in self.wheels if ts >= t0]
        vcu = [f.ts for f in self.since(t0, ID_VCU)]
        return Lap("partial", self._current_scale(), self.period, t0, [], wheel, corr,
                   [], vcu)

    # --- the time scale ------------------------------------------------------------------
    def calibrate(self) -> float:
        """Choose the time scale (once per session) and record the NMPC lap of the trial.

        Candidates at which the gateway's cycle, timed in this process on a short lockstep
        run, would take more than SCREEN_SHARE of the period are not tried (the daemon
        shares the machine with the plant and its own receive thread). For each other
        candidate, smallest first: start the NMPC daemon, then the plant (so the
        plant's first lap runs with the gateway from its start, as in lockstep) and watch
        that lap (its first RECORD_S seconds, the bump included). The candidate passes when
        the plant logged no late step and the deadlines cost at most 1 % of the cycles
        (Trial.lost_cycles: a missed deadline, see Lap.misses, one cycle; an NMPC solve over
        its budget, a fault, safety.recovery_s of cycles as well). A failing trial is stopped as
        soon as it fails, and its daemon's exact exit counts are kept. The passing trial's
        daemon and plant stay up, its lap is the NMPC lap. A scale given with --time-scale
        is tried alone and used even when its trial fails (that test then fails).
        """
        if self.scale is not None:
            return self.scale
        cycle_ms = 0.0
        if self.forced_scale is None:
            cycle_ms = measure_cycle_ms()
            self.note(f"the gateway's cycle in this process (lockstep, NMPC): {cycle_ms:.1f} "
                      f"ms; candidates with a period under {1 / SCREEN_SHARE:g} times that "
                      f"are not tried")
        for i, scale in enumerate(self.candidates):
            trial = Trial(scale)
            self.trials.append(trial)
            if cycle_ms > SCREEN_SHARE * self.period * 1e3 * scale and i < len(
                    self.candidates) - 1:
                trial.reason = (f"not tried: the gateway's cycle takes {cycle_ms:.1f} ms in "
                                f"this machine, more than {SCREEN_SHARE:.0%} of the "
                                f"{self.period * 1e3 * scale:g} ms period")
                self.note(f"time scale {scale:g}: FAIL ({trial.reason})")
                continue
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
        from nmpc.ocp import NmpcSettings

        trial.budget_ms = NmpcSettings().budget_ms * scale

        def abort() -> str | None:
            trial.solve_ms = [s.solve_ms for s in self.statuses_since(plant.first_frame)
                              if s.solve_ms > 0.0]
            trial.plant_late = plant.late()
            so_far = self.lap_so_far(plant.first_frame)
            trial.misses = so_far.misses()
            trial.max_wheel_gap = so_far.max_wheel_gap()  # an aborted lap reports it too
            trial.solver_late = solver_budget_failures(run.proc.read_log())
            trial.reached_s = (self.wheels[-1][0] - plant.first_frame) / scale
            if trial.plant_late:
                return "the plant logged a late step"
            if trial.lost_cycles(self.recovery_cycles) > budget:
                return (f"{trial.misses} deadline misses and {trial.solver_late} NMPC solves "
                        f"over budget (limit {budget} cycles lost)")
            return None

        lap = self.record_lap(f"nmpc x{scale:g}", plant.first_frame - 1e-3, abort=abort)
        trial.reason = abort() or ""
        trial.lap = lap
        trial.cycles = len(lap.wheel_ts) - 1
        trial.misses = lap.misses()
        trial.max_wheel_gap = lap.max_wheel_gap()
        trial.reached_s = lap.sim(lap.wheel_ts[-1]) if lap.wheel_ts else 0.0
        trial.passed = not trial.reason and (
            trial.lost_cycles(self.recovery_cycles) <= OVERRUN_LIMIT * max(trial.cycles, 1))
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
