"""The timing bound: the objective's gradient, the robust optimum, the report, the CLI."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gateway.tools import bound_cmd
from gateway.tools import bound_opt as opt
from gateway.tools.bound_timing import TimingBound, TimingObjective, _window
from gateway.tools.study import MODEL_PRESET_DIR


class _Quadratic:
    """A stand-in for a plant's shooting objective: a fixed target its knots should meet."""

    a_d = 200.0

    def __init__(self, target: np.ndarray) -> None:
        self.target = target
        self.n = target.size

    def __call__(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        e = u - self.target
        return float(e @ e), 2.0 * e


def _plants(target: np.ndarray, offsets: tuple[int, ...]) -> TimingObjective:
    """Plants whose knots start `offset` cycles into the shared sequence (a plant with a
    shorter delay meets the same road event at a later gateway cycle)."""
    n = target.size - max(offsets)
    return TimingObjective([(o, _Quadratic(target[o:o + n])) for o in offsets])  # type: ignore[misc]


def test_objective_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    obj = _plants(rng.normal(size=24), (0, 1, 2, 4))
    u = rng.normal(size=24)
    _, g = obj(u)
    for i in (0, 5, 10, 19, 23):
        du = np.zeros_like(u)
        du[i] = 1e-6
        fd = (obj(u + du)[0] - obj(u - du)[0]) / 2e-6
        assert fd == pytest.approx(g[i], rel=1e-5, abs=1e-8)


def test_robust_optimum_is_spread_out_where_the_nominal_one_is_sharp() -> None:
    """Each plant needs a pulse at its own cycle: one plant alone gets the pulse itself;
    three whose pulses are a cycle apart get a smaller, wider one, which loses less on the
    plant it was not aimed at."""
    lo, hi = np.full(23, -5.0), np.full(23, 5.0)

    def pulse_at(k: int) -> np.ndarray:
        t = np.zeros(23)
        t[k] = 1.0
        return t

    def solve(obj: TimingObjective) -> np.ndarray:
        return opt.optimise([obj], {"zero": np.zeros(23)}, lo, hi, iterations=(200,))[0].u

    def plant(k: int) -> TimingObjective:
        return TimingObjective([(0, _Quadratic(pulse_at(k)))])  # type: ignore[list-item]

    nominal = solve(plant(11))
    robust = solve(TimingObjective([(0, _Quadratic(pulse_at(k))) for k in (10, 11, 12)]))  # type: ignore[misc]
    assert nominal[11] == pytest.approx(1.0, abs=1e-3)
    assert robust[11] < 0.6 and robust[10] > 0.1 and robust[12] > 0.1

    def worst(u: np.ndarray) -> float:
        return max(plant(k)(u)[0] for k in (10, 11, 12))

    assert worst(robust) < worst(nominal)


def test_window_pads_with_zeros() -> None:
    assert _window(np.array([1.0, 2.0, 3.0]), 1, 5).tolist() == [2.0, 3.0, 0.0, 0.0]


def _report() -> TimingBound:
    red = {c: {"rms_acc_error": [1.0 + i, 5.0, 3.0], "vdv": [2.0, 4.0, 6.0 + i]}
           for i, c in enumerate(("nmpc", "bound", "bound_timing"))}
    return TimingBound("step", 10, [90.0, 100.0, 110.0], red, 1.5, 12.0, {"zero": 1.5},
                       [0.0, 1.0])


def test_report_json_and_table(capsys: pytest.CaptureFixture[str]) -> None:
    data = _report().to_json()
    assert data["min_reduction_pct"]["bound"]["rms_acc_error"] == 2.0
    assert data["mean_reduction_pct"]["bound_timing"]["vdv"] == pytest.approx(14.0 / 3)
    bound_cmd._print_timing(data)
    out = capsys.readouterr().out
    assert "+-10 ms" in out
    row = next(line for line in out.splitlines() if line.startswith("bound_timing vdv"))
    assert row.split()[-2:] == ["2.0", "4.7"]  # least and mean over the delays


def test_cli_takes_the_spread() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    bound_cmd.add_subparser(sub)
    args: Any = parser.parse_args(["bound", "--timing-spread", "20"])
    assert args.timing_spread == 20
    assert parser.parse_args(["bound"]).timing_spread == 0


@pytest.mark.slow
def test_timing_bound_on_the_step(tmp_path_factory: pytest.TempPathFactory,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A short optimisation on the step for delays of 90, 100 and 110 ms: the timing bound
    is measured on each plant, and on the delays it was not aimed at alone it does better
    than the plain bound, which is aimed at 100 ms."""
    from gateway.config import load_config
    from gateway.tools import bound
    from gateway.tools.bound_timing import timing_bound
    from sim.params import load_params
    from sim.scenario import load_scenario

    cache = tmp_path_factory.mktemp("timing-cache")
    monkeypatch.setattr(bound, "cache_dir", lambda: cache)
    monkeypatch.setattr(opt, "SMOOTHING", (2000.0,))
    monkeypatch.setattr(opt, "ITERATIONS", (40,))
    out = tmp_path_factory.mktemp("timing-out")
    # the rigid controller's sequences as the starts (the bounds are local optima, and
    # these short searches keep close to their starts)
    cfg = load_config(MODEL_PRESET_DIR / "rigid.yaml")
    tb = timing_bound(cfg, load_scenario("step"), load_params(), spread_ms=10, out=out)
    assert tb.delays_ms == [90.0, 100.0, 110.0] and not tb.cached
    data = tb.to_json()
    for c in ("nmpc", "bound", "bound_timing"):
        assert all(len(v) == 3 for v in data["reduction_pct"][c].values())
    least = data["min_reduction_pct"]
    assert least["bound_timing"]["rms_acc_error"] > least["bound"]["rms_acc_error"]
    assert least["bound_timing"]["rms_acc_error"] > 0.0
    # the plain bound is the better one on the delay it was made for
    red = data["reduction_pct"]
    assert red["bound"]["rms_acc_error"][1] > red["bound_timing"]["rms_acc_error"][1]
    assert tb.objective <= min(tb.starts.values()) + 1e-9
    assert (out / "bound_timing.log").exists()
    again = timing_bound(cfg, load_scenario("step"), load_params(), spread_ms=10)
    assert again.cached and again.reduction_pct == tb.reduction_pct
