"""Closed loop on a real vcan0: `quadgw plant` and `quadgw run` as separate processes.

The tier's time scale is chosen here (the smallest candidate at which the plant and the
NMPC daemon keep their deadlines in this machine, see `VcanBench.calibrate`), then one lap
of zebra-bump with the NMPC daemon and one with the passive daemon are recorded by
`candump`. `quadgw analyze` on the two laps (candump files with the timestamps turned back
into simulated time) must show the NMPC beating passive by the lockstep run's margin:

- the NMPC lap's reduction of rms_acc_error and of vdv within MARGIN_PP percentage points
  of the lockstep run's (computed in this process with `gateway.tools.lockstep.run_lockstep` and
  `gateway.tools.analyze.analyze_trace`, the code behind `quadgw analyze`),
- the NMPC better than passive on both,
- the passive lap's KPIs within PASSIVE_REL of the lockstep passive ones (same plant, same
  seed: only the bus timing differs).

Every closed-loop daemon's exit line must show overruns <= 1 % of its cycles.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from vcan_bench import VcanBench
    from vcan_frames import DaemonRun, Lap

pytestmark = pytest.mark.vcan

SCENARIO = "zebra-bump"
MARGIN_PP = 10.0  # percentage points between the vcan0 and the lockstep KPI reductions
PASSIVE_REL = 0.05  # relative difference of the passive KPIs, vcan0 against lockstep
COMPARED = ("rms_acc_error", "vdv")
OVERRUN_LIMIT = 0.01


def check_exit(run: DaemonRun) -> dict[str, float]:
    """The daemon exited 0 with its `stopped` line; overruns within 1 % of its cycles."""
    assert run.returncode == 0, run.proc.read_log()[-3000:]
    assert run.stopped is not None, f"no `stopped` line:\n{run.proc.read_log()[-3000:]}"
    cycles, overruns = run.stopped["cycles"], run.stopped["overruns"]
    assert cycles > 0
    assert overruns <= OVERRUN_LIMIT * cycles, run.stopped
    return run.stopped


def exit_text(run: DaemonRun) -> str:
    s = run.stopped or {}
    keys = ("cycles", "overruns", "skipped", "active_cycles", "fault_cycles", "solver_failures",
            "tx_errors", "bad_frames")
    pct = 100.0 * s.get("overruns", 0) / max(s.get("cycles", 1), 1)
    return (f"{run.name} exit {run.returncode}: " + " ".join(
        f"{k}={s.get(k, float('nan')):.0f}" for k in keys) + f" (overruns {pct:.2f} %); gc "
        f"pauses {s.get('gc_pauses', float('nan')):.0f}, longest "
        f"{s.get('gc_max_ms', float('nan')):.1f} ms")


def lap_text(lap: Lap) -> str:
    active = sum(c.active for c in lap.corrections)
    return (f"{lap.label} lap: {len(lap.frames)} frames, {len(lap.wheel_ts)} wheel-speed and "
            f"{len(lap.corrections)} correction frames, {active} active, "
            f"{lap.misses()} deadline misses, longest wheel-speed gap "
            f"{lap.max_wheel_gap():.2f} periods; {lap.lead_text()}")


def test_time_scale_is_the_smallest_that_keeps_deadlines(vcan_bench: VcanBench) -> None:
    bench = vcan_bench
    scale = bench.calibrate()
    chosen = bench.trials[-1]
    for trial in bench.trials[:-1]:
        assert not trial.passed and trial.scale < scale
    how = "given with --time-scale" if bench.forced_scale is not None else (
        f"auto from {', '.join(f'{s:g}' for s in bench.candidates)}")
    bench.note(f"time scale {scale:g} ({how}); {chosen.text()}")
    assert chosen.passed, chosen.text()
    assert chosen.lap is not None
    assert not chosen.plant_late
    assert chosen.misses <= OVERRUN_LIMIT * chosen.cycles
    assert chosen.cycles >= round(bench.record_s / bench.period) - 1


def test_nmpc_lap_on_vcan0(vcan_bench: VcanBench) -> None:
    """The NMPC lap: one correction frame per cycle, and it corrects."""
    bench = vcan_bench
    bench.calibrate()
    lap = bench.nmpc_lap
    assert lap is not None, "no NMPC lap was recorded"
    bench.note(lap_text(lap))
    assert abs(len(lap.corrections) - len(lap.wheel_ts)) <= 2, lap_text(lap)
    assert sum(c.active for c in lap.corrections) > 0.5 * len(lap.wheel_ts), lap_text(lap)
    assert max(abs(c.value) for c in lap.corrections) > 0.5  # it did correct


def test_gateway_follows_the_scenario_restart(vcan_bench: VcanBench) -> None:
    """--loop: the scenario starts again (the vehicle back at its start, ~57 m behind);
    the gateway has to localise again and be ACTIVE again in the next lap."""
    bench = vcan_bench
    scale = bench.calibrate()
    lap = bench.nmpc_lap
    if lap is None or bench.daemon is None or bench.plant is None:
        pytest.fail("no NMPC lap with its daemon and plant running")
    t1: float = bench.wait_for("the scenario's restart", lambda: bench.lap_start_after(
        lap.t0 + 1.0), (bench.lap_s + 2.0) * scale + 60.0)
    limit = t1 + 2.5 * scale  # ACTIVE after 0.54 s in lockstep
    bench.wait_for("2.5 s (sim) into the next lap", lambda: bench.wheels[-1][0] > limit,
                   3.0 * scale + 60.0)
    # the vehicle starts from standstill: out of ACTIVE first (STANDBY below 5 km/h), then
    # ACTIVE again (after 0.54 s in lockstep)
    after = [c for c in bench.corrections_since(t1) if c.ts <= limit]
    off = next((i for i, c in enumerate(after) if not c.active), len(after))
    back = [c for c in after[off:] if c.active]
    last = [s for s in bench.statuses_since(t1) if s.ts <= limit][-1:]
    bench.note(f"scenario restart: {'ACTIVE again after ' if back else 'not ACTIVE within '}"
               f"{((back[0].ts if back else limit) - t1) / scale:.2f} s (sim); last "
               f"GW_Status {last[0].state_name + f' faults=0x{last[0].faults:X}' if last else '-'}")
    assert off < len(after), "the gateway stayed ACTIVE through the restart"
    assert back, (f"the gateway did not come back after the scenario restart; last status "
                  f"{last}; daemon log:\n{bench.daemon.proc.read_log()[-1500:]}")


def test_nmpc_daemon_exit(vcan_bench: VcanBench) -> None:
    """SIGTERM to the NMPC lap's daemon: exit 0, overruns and late solves within 1 %."""
    bench = vcan_bench
    bench.calibrate()
    if bench.daemon is None or bench.daemon.kind != "nmpc":
        pytest.fail("the NMPC lap's daemon is not running")
    run = bench.stop_daemon()
    bench.note(exit_text(run))
    stopped = check_exit(run)
    missed = stopped["overruns"] + stopped["solver_failures"]
    assert missed <= OVERRUN_LIMIT * stopped["cycles"], stopped
    check_restart_frames(bench, run)


def check_restart_frames(bench: VcanBench, run: DaemonRun) -> None:
    """On this bus (the plant and the daemon only) the one kind of bad frame is an
    implausible one right after a lap start: at the --loop restart the vehicle is back at
    its start (wheel speeds, GPS position and the GPS clocks jump). A checked input rejects
    what comes within its timeout of its last good frame, then holds the next frame until a
    second agrees with it (unconfirmed, not a bad frame): at most timeout / period + 1 bad
    frames per checked message and restart, none later than that after the lap start. The
    daemon's counts (bad, implausible, unconfirmed) equal its trace (the frames it received)
    replayed through the same checks."""
    from gateway.common.codec import BadFrame, Codec, FrameError
    from gateway.config import load_config
    from gateway.plausibility import CHECKED, rx_checker

    stopped = run.stopped or {}
    scale, table = run.scale, Codec().table
    own = {s.frame_id for s in table.sent_by("GW")}  # nothing else sends on those here
    checker = rx_checker(load_config(), Codec())
    bad = []
    for f in bench.read_frames(run.trace):
        if f.can_id in own:
            continue
        res = checker.check(f.message(), f.ts / scale)
        if isinstance(res, BadFrame) and res.kind is not FrameError.UNCONFIRMED:
            bad.append((f.ts, res))  # a held first frame is no bad frame
    starts: list[float] = []
    while (s := bench.lap_start_after(starts[-1] + 1e-6 if starts else run.launched)
           ) is not None and s < run.stop_signal_at:
        starts.append(s)
    per_restart = sum(round(table.by_name[n].timeout_s / table.by_name[n].period_s) + 1
                      for n in CHECKED)

    def after_start(ts: float, name: str) -> bool:
        spec = table.by_name.get(name)
        reach = 2.0 * spec.timeout_s * scale if spec is not None and name in CHECKED else -1.0
        return any(s - bench.period * scale <= ts <= s + reach for s in starts)

    late = [(ts, b.kind.value, b.name, b.detail) for ts, b in bad if not after_start(ts, b.name)]
    implausible = checker.stats.bad[FrameError.IMPLAUSIBLE]
    by_name = Counter(b.name for _, b in bad)
    bench.note(f"{run.name}: {len(starts)} lap start(s) on the bus during its run; "
               f"bad_frames={stopped.get('bad_frames', -1):.0f} implausible="
               f"{stopped.get('implausible', -1):.0f} (its trace replayed: {len(bad)}, "
               f"implausible {implausible}: {dict(by_name)}; unconfirmed "
               f"{checker.stats.unconfirmed} (daemon {stopped.get('unconfirmed', -1):.0f}); "
               f"at most {per_restart} a lap start)")
    assert stopped["bad_frames"] == len(bad) == implausible, (stopped, bad[:5])
    assert stopped["implausible"] == implausible, stopped
    assert stopped["unconfirmed"] == checker.stats.unconfirmed, stopped
    assert not late, late[:5]
    assert implausible <= per_restart * len(starts), (implausible, by_name)


def test_passive_lap_on_vcan0(vcan_bench: VcanBench) -> None:
    """The passive daemon up first, then a fresh plant: its first lap, as in lockstep."""
    bench = vcan_bench
    scale = bench.calibrate()
    if bench.daemon is not None:  # the NMPC test did not run
        bench.stop_daemon()
    run = bench.start_daemon("passive", scale)
    if bench.plant is not None:
        bench.stop_plant()
    plant = bench.start_plant(scale)
    lap = bench.record_lap("passive", plant.first_frame - 1e-3)
    bench.passive_lap = lap
    bench.note(lap_text(lap))
    bench.stop_daemon()
    bench.note(exit_text(run))
    check_exit(run)
    assert not plant.late(), "the plant logged a late step"
    # (its deadline misses are only reported: the passive correction is zero either way)
    # the passive controller's correction is zero (sent CorrectionActive while ACTIVE)
    assert lap.corrections and all(c.value == 0.0 for c in lap.corrections)


def test_quadgw_analyze_nmpc_beats_passive_like_lockstep(vcan_bench: VcanBench) -> None:
    bench = vcan_bench
    if bench.nmpc_lap is None or bench.passive_lap is None:
        pytest.fail("the NMPC or the passive lap is missing (see the tests before)")
    passive = bench.passive_lap.write_scaled(bench.dir / "vcan-passive.log")
    nmpc = bench.nmpc_lap.write_scaled(bench.dir / "vcan-nmpc.log")
    from gateway.config import load_config
    from gateway.tools.runs import scenario_event
    from sim.scenario import load_scenario

    ev = scenario_event(load_scenario(SCENARIO), load_config())
    event = f"{ev.start_m:g}:{ev.end_m:g}"
    res = bench.run_quadgw("analyze", passive, nmpc, "--json", "--event-m", event)
    assert res.returncode == 0, res.stderr
    ref = bench.reference()
    # the gateway ACTIVE about as long as in lockstep (a fault, an overrun or a late
    # solve, costs recovery_s: 20 cycles)
    active = sum(c.active for c in bench.nmpc_lap.corrections)
    expected = ref.active_until(bench.record_s)
    bench.note(f"NMPC lap: ACTIVE in {active} cycles, lockstep in {expected} (first "
               f"{bench.record_s:g} s)")
    out = json.loads(res.stdout)
    vcan = {"passive": out["kpis"][0], "nmpc": out["kpis"][1]}
    red = out["reduction_pct"]
    for key in COMPARED:
        bench.note(
            f"{key}: vcan0 passive {vcan['passive'][key]:.4f} nmpc {vcan['nmpc'][key]:.4f} "
            f"reduction {red[key]:.1f} %; lockstep passive {ref.kpis['passive'][key]:.4f} "
            f"nmpc {ref.kpis['nmpc'][key]:.4f} reduction {ref.reduction[key]:.1f} %; "
            f"margin {red[key] - ref.reduction[key]:+.1f} pp (limit {MARGIN_PP:g})")
    others = ", ".join(f"{k} {v:.1f} % (lockstep {ref.reduction[k]:.1f} %)"
                       for k, v in red.items() if k not in COMPARED and v is not None)
    bench.note(f"other reductions on vcan0: {others}")
    for key in COMPARED:
        assert vcan["nmpc"][key] < vcan["passive"][key], (key, vcan)
        assert abs(red[key] - ref.reduction[key]) <= MARGIN_PP, (key, red[key], ref.reduction)
        rel = abs(vcan["passive"][key] / ref.kpis["passive"][key] - 1.0)
        assert rel <= PASSIVE_REL, (key, vcan["passive"][key], ref.kpis["passive"][key])
    assert active >= 0.9 * expected, (active, expected)
    assert all(not t["bad_frames"] for t in out["traces"]), out["traces"]
    assert not [w for t in out["traces"] for w in t["warnings"]], out["traces"]
