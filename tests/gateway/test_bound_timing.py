"""The timing bound: the shift and its adjoint, the objective's gradient, the report."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gateway.tools import bound_cmd
from gateway.tools import bound_opt as opt
from gateway.tools.bound_timing import TimingBound, TimingObjective, shifted, shifted_back


def test_shift_moves_the_sequence_and_pads_zeros() -> None:
    u = np.array([1.0, 2.0, 3.0, 4.0])
    assert shifted(u, 1).tolist() == [0.0, 1.0, 2.0, 3.0]  # a longer delay: later
    assert shifted(u, -2).tolist() == [3.0, 4.0, 0.0, 0.0]  # a shorter one: earlier
    assert shifted(u, 0).tolist() == u.tolist()


@pytest.mark.parametrize("s", [-3, -1, 0, 2, 5])
def test_shifted_back_is_the_adjoint(s: int) -> None:
    rng = np.random.default_rng(s + 10)
    u, g = rng.normal(size=12), rng.normal(size=12)
    assert float(shifted(u, s) @ g) == pytest.approx(float(u @ shifted_back(g, s)))


class _Quadratic:
    """A stand-in for the shooting objective: a fixed target the sequence should meet at
    the plant (so that only the right timing reaches it)."""

    a_d = 200.0

    def __init__(self, target: np.ndarray) -> None:
        self.target = target

    def __call__(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        e = u - self.target
        return float(e @ e), 2.0 * e


def test_objective_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    target = rng.normal(size=20)
    obj = TimingObjective(_Quadratic(target), (-2, -1, 0, 1, 2))  # type: ignore[arg-type]
    u = rng.normal(size=20)
    _, g = obj(u)
    for i in (0, 5, 10, 19):
        du = np.zeros_like(u)
        du[i] = 1e-6
        fd = (obj(u + du)[0] - obj(u - du)[0]) / 2e-6
        assert fd == pytest.approx(g[i], rel=1e-5, abs=1e-8)


def test_robust_optimum_is_spread_out_where_the_nominal_one_is_sharp() -> None:
    """A pulse that must land at one step: the nominal optimum is the pulse itself; over
    timings +-1 it is a smaller, wider one, which loses less when the timing is off."""
    target = np.zeros(21)
    target[10] = 1.0
    lo, hi = np.full(21, -5.0), np.full(21, 5.0)
    nominal = opt.optimise([TimingObjective(_Quadratic(target), (0,))],  # type: ignore[arg-type]
                           {"zero": np.zeros(21)}, lo, hi, iterations=(200,))[0].u
    robust = opt.optimise([TimingObjective(_Quadratic(target), (-1, 0, 1))],  # type: ignore[arg-type]
                          {"zero": np.zeros(21)}, lo, hi, iterations=(200,))[0].u
    assert nominal[10] == pytest.approx(1.0, abs=1e-3)
    assert robust[10] < 0.6 and robust[9] > 0.1 and robust[11] > 0.1

    def worst(u: np.ndarray) -> float:
        return max(_Quadratic(target)(shifted(u, s))[0] for s in (-1, 0, 1))

    assert worst(robust) < worst(nominal)


def _report() -> TimingBound:
    red = {c: {"rms_acc_error": [1.0 + i, 5.0, 3.0], "vdv": [2.0, 4.0, 6.0 + i]}
           for i, c in enumerate(("nmpc", "bound", "bound_timing"))}
    return TimingBound("step", 10, [90.0, 100.0, 110.0], red, 1.5, 12.0)


def test_report_json_and_table(capsys: pytest.CaptureFixture[str]) -> None:
    data = _report().to_json()
    assert data["min_reduction_pct"]["bound"]["rms_acc_error"] == 2.0
    assert data["mean_reduction_pct"]["bound_timing"]["vdv"] == pytest.approx(14.0 / 3)
    bound_cmd._print_timing(data)
    out = capsys.readouterr().out
    assert "+-10 ms" in out
    row = next(line for line in out.splitlines() if line.startswith("bound_timing vdv"))
    assert row.split()[-2:] == ["2.0", "4.7"]  # least and mean over the delays


def test_cli_takes_the_spread(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    bound_cmd.add_subparser(sub)
    args: Any = parser.parse_args(["bound", "--timing-spread", "20"])
    assert args.timing_spread == 20
    assert parser.parse_args(["bound"]).timing_spread == 0
