"""The optimal control problem of eq 34 on the delay-extended variable-step grid.

Delay handling. The powertrain answers a command after a pure delay D. The controller is
given the total commands already sent but not yet applied (``pending``: one per loop
period over D, oldest first; ``pending[0]`` reaches the motor now) and propagates the
state through the delay with them before the optimised horizon starts at t = D. The road
preview therefore starts at the current wheel positions and covers D plus the horizon:
this is the paper's "preview supplied with an offset equal to the pure delay" (§6.2)
made explicit, and the correction computed now acts from t = D.

Run-time delay and lag. D and the motor lag (eq 27) are parameters of the compiled
function, so that the gateway can follow an identified powertrain without recompiling:
the delay part has one interval per loop period up to the largest delay (``max_delay_s``),
each of a parametric length (`delay_intervals`): D = n periods + a fraction f is the
last n intervals of a full period, one of f before them and zero-length ones (identity
steps) before that. ``pending`` keeps one command per interval, oldest first.
The total mass is a parameter too (`ParamLayout.mass`), for an estimated load: the
sprung centre of mass and the static loads follow it (`nmpc.model._mass_entries`).

Time grid. D in loop periods, then the control steps (default four of 10 ms and four of
50 ms: their sum is 0.24 s, although §6.2 calls the horizon 200 ms). Each interval is
integrated with RK4 substeps no longer than ``substep``; the preview (eq 44) has one row
per integration node from t = 0 to the end, columns w [m] at FL, FR, RL, RR then
tan(beta) at FL, FR, RL, RR (linearly interpolated at RK4 midpoints).

Cost (eq 34) as a Gauss-Newton residual r with J = 0.5*|r|^2: the acceleration error
a - a_ref (eqs 35-37; a_ref from the driver's request at the current speed, constant over
the horizon, eq 36) at every horizon node but the last weighted by sqrt(q_acc*h) with h
the following substep (rectangle quadrature of the stage cost), the last one by
sqrt(q_terminal); sqrt(r_du) times the change of correction, the first one measured from
the previous applied correction; sqrt(r_u) times each correction; and, as a second output
of z in eq 34, the speed error v - v_ref at every horizon node weighted by sqrt(q_speed*h),
where v_ref(t) = v0 + speed_offset + a_ref*t continues the driver's reference speed (eq 37
integrated by the gateway; `speed_offset` is how far the vehicle has fallen behind it), so
that the speed lost on a bump is given back (q_speed 0, the packaged value, is eq 35's
acceleration alone); and, with `lash_rate_weight` > 0, the lash-zone rate term
(`lash_rate_row`). Decision variables: one
piecewise-constant correction per control step, bounded by +-corr_max and by the motor
limits on request plus correction (eq 38).

Other prediction models. `params` is the quadricycle's `ModelParams`, or any object of the
`PredictionModel` protocol (the paper's SUV models of `nmpc.suv`, eqs 28-33 / 5-27): the
same grid, preview layout, cost and constraints, with that model's state size, dynamics,
output (eq 35) and reference (eq 37), which may depend on the driver's request.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Protocol, TypeAlias

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from gateway.common.schema import rng
from nmpc.model import IX_TM, N_STATES, ModelParams, body_accel, drag, dynamics, rolling_resistance

FloatArray = NDArray[np.float64]

QP_SOLVERS = ("daqp", "qpoases", "osqp", "hpipm")


class PredictionModel(Protocol):
    """A prediction model other than the quadricycle's (see the module docstring)."""

    @property
    def n_states(self) -> int: ...
    @property
    def pure_delay(self) -> float: ...
    @property
    def torque_min(self) -> float: ...
    @property
    def torque_max(self) -> float: ...

    def derivative(self, x: Any, cmd: Any, w: Any, tan_beta: Any, torque_request: Any) -> Any:
        """dx/dt (CasADi) under the total motor command `cmd`."""

    def accel(self, x: Any, torque_request: Any) -> Any:
        """Output z of eq 35, the body's longitudinal acceleration."""

    def reference(self, torque_request: Any, v: Any) -> Any:
        """Eq 37: the flat-road acceleration of the driver's request."""


Model: TypeAlias = "ModelParams | PredictionModel"


@dataclass(frozen=True)
class NmpcSettings:
    """Controller settings.

    Weights in SI: q_acc per (m/s^2)^2 s (stage integral), q_terminal per (m/s^2)^2,
    r_du and r_u per (N m)^2 per step. delay_s None takes the vehicle's pure delay
    (ModelParams.pure_delay); max_delay_s (None: the delay) is the largest delay the
    compiled function accepts at run time. The default steps sum to 0.24 s (the paper's
    "200 ms" horizon of 4 x 10 ms + 4 x 50 ms). `prepare`: the real-time iteration's
    preparation phase (`nmpc.solver`): the first Gauss-Newton step of a solve takes its
    Jacobian from the previous solve's parameters predicted one period on, computed after
    that solve, and only evaluates the residual once the measurements are in.
    `prepare_iterations` (with `prepare`): Gauss-Newton steps the preparation takes first,
    on that predicted problem, so that a solve's `iterations` after the measurements start
    from a sequence already near its optimum (Diehl's advanced-step real-time iteration:
    the work of several iterations, the latency of one).
    """

    steps: tuple[float, ...] = (0.01,) * 4 + (0.05,) * 4
    substep: float = field(default=0.01, metadata=rng(1e-4, 0.1))
    iterations: int = field(default=1, metadata=rng(1, 50))
    qp_solver: str = field(default="daqp", metadata={"choices": QP_SOLVERS})
    q_acc: float = field(default=3.0, metadata=rng(0.0, 1e9))
    q_terminal: float = field(default=0.01, metadata=rng(0.0, 1e9))
    r_du: float = field(default=3e-4, metadata=rng(0.0, 1e9))
    r_u: float = field(default=1e-6, metadata=rng(0.0, 1e9))
    q_speed: float = field(default=0.0, metadata=rng(0.0, 1e9))
    corr_max: float = field(default=15.0, metadata=rng(0.0, 2000.0))
    lash_margin: float | None = field(default=None, metadata=rng(0.0, 2000.0))
    lash_rate_weight: float = field(default=1e-4, metadata=rng(0.0, 1e9))
    lash_band_nm: float = field(default=2.0, metadata=rng(1e-3, 1000.0))
    delay_s: float | None = field(default=None, metadata=rng(0.0, 1.0))
    max_delay_s: float | None = field(default=None, metadata=rng(0.0, 1.0))
    loop_dt: float = field(default=0.01, metadata=rng(1e-3, 0.1))
    budget_ms: float = field(default=5.0, metadata=rng(1e-6, 1e4))
    prepare: bool = True
    prepare_iterations: int = field(default=0, metadata=rng(0, 50))
    compile: bool = True
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                continue
            lo, hi = f.metadata.get("min"), f.metadata.get("max")
            if not math.isfinite(value) or (lo is not None and value < lo) or (
                    hi is not None and value > hi):
                raise ValueError(f"NmpcSettings.{f.name}: invalid value {value!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"NmpcSettings.qp_solver: one of {QP_SOLVERS}, got {self.qp_solver!r}")
        if not self.steps or any(not (0.0 < s <= 1.0) for s in self.steps):
            raise ValueError("NmpcSettings.steps: a non-empty list of steps in (0, 1] s")
        if self.q_acc + self.q_terminal <= 0.0:
            raise ValueError("NmpcSettings: q_acc and q_terminal cannot both be zero")

    def delay(self, params: Model) -> float:
        """The pure delay the controller compensates (the vehicle's when not set)."""
        return params.pure_delay if self.delay_s is None else self.delay_s

    def n_pending(self, params: Model) -> int:
        """Commands in flight: the largest delay in loop periods (rounded up)."""
        top = self.delay(params) if self.max_delay_s is None else self.max_delay_s
        if self.delay(params) > top + 1e-9:
            raise ValueError("NmpcSettings: delay_s above max_delay_s")
        return math.ceil(top / self.loop_dt - 1e-6)


@dataclass(frozen=True)
class Grid:
    """Integration nodes of the delay part and the horizon."""

    sub_h: tuple[float, ...]  # length of each RK4 substep
    sub_input: tuple[int, ...]  # index into [pending..., controls...] driving it
    n_pending: int
    n_controls: int
    first_horizon_node: int
    control_starts: tuple[float, ...]  # start times of the control steps, from t = D
    loop_dt: float = 0.01
    delay_sub: int = 1  # RK4 substeps per delay interval

    @property
    def n_nodes(self) -> int:
        return len(self.sub_h) + 1

    @property
    def node_times(self) -> FloatArray:
        return np.concatenate(([0.0], np.cumsum(self.sub_h)))

    def delay_intervals(self, delay: float) -> FloatArray:
        """Lengths of the delay intervals for a pure delay `delay` (module docstring)."""
        dt, n_max = self.loop_dt, self.n_pending
        if not 0.0 <= delay <= n_max * dt + 1e-9:
            raise ValueError(f"delay {delay} s outside 0..{n_max * dt:.3f} s")
        n = min(math.floor(delay / dt + 1e-9), n_max)
        out = np.zeros(n_max)
        if n:
            out[n_max - n:] = dt
        if n < n_max:
            out[n_max - n - 1] = max(delay - n * dt, 0.0)
        return out

    def node_times_for(self, delay: float) -> FloatArray:
        """Node times with the delay part of length `delay`."""
        d = np.repeat(self.delay_intervals(delay) / self.delay_sub, self.delay_sub)
        h = np.concatenate((d, self.sub_h[self.first_horizon_node:]))
        return np.concatenate(([0.0], np.cumsum(h)))


def make_grid(settings: NmpcSettings, params: Model) -> Grid:
    """Substeps of the delay intervals (lengths for the configured delay) then of the
    control steps."""
    n_pend = settings.n_pending(params)
    delay_sub = max(1, math.ceil(settings.loop_dt / settings.substep - 1e-9))
    sub_h: list[float] = []
    sub_input: list[int] = []
    first = 0
    for k, h in enumerate([settings.loop_dt] * n_pend + list(settings.steps)):
        if k == n_pend:
            first = len(sub_h)
        n_sub = delay_sub if k < n_pend else max(1, math.ceil(h / settings.substep - 1e-9))
        sub_h += [h / n_sub] * n_sub
        sub_input += [k] * n_sub
    starts = tuple(float(t) for t in np.concatenate(([0.0], np.cumsum(settings.steps)[:-1])))
    grid = Grid(tuple(sub_h), tuple(sub_input), n_pend, len(settings.steps), first, starts,
                settings.loop_dt, delay_sub)
    d = np.repeat(grid.delay_intervals(settings.delay(params)) / delay_sub, delay_sub)
    return replace(grid, sub_h=tuple(float(x) for x in d) + grid.sub_h[first:])


@dataclass(frozen=True)
class ParamLayout:
    """Slices of the packed parameter vector.

    p = [x0, preview (row-major), pending, T_req, u_prev, q_acc, q_terminal, r_du, r_u,
    q_speed, speed_offset, delay interval lengths, motor lag, total mass]:
    the weights, the delay, the lag and the mass are parameters, so that one compiled
    function serves every tuning, every identified powertrain and every estimated load.
    """

    n_nodes: int
    n_pending: int
    n_states: int = N_STATES

    @property
    def x0(self) -> slice:
        return slice(0, self.n_states)

    @property
    def preview(self) -> slice:
        return slice(self.n_states, self.n_states + 8 * self.n_nodes)

    @property
    def pending(self) -> slice:
        start = self.preview.stop
        return slice(start, start + self.n_pending)

    @property
    def torque_request(self) -> int:
        return self.n_states + 8 * self.n_nodes + self.n_pending

    @property
    def prev_correction(self) -> int:
        return self.torque_request + 1

    @property
    def weights(self) -> slice:
        return slice(self.torque_request + 2, self.torque_request + 7)

    @property
    def speed_offset(self) -> int:
        return self.torque_request + 7

    @property
    def delay_h(self) -> slice:
        return slice(self.torque_request + 8, self.torque_request + 8 + self.n_pending)

    @property
    def motor_lag(self) -> int:
        return self.torque_request + 8 + self.n_pending

    @property
    def mass(self) -> int:
        return self.torque_request + 9 + self.n_pending

    @property
    def size(self) -> int:
        return self.torque_request + 10 + self.n_pending


@dataclass(frozen=True)
class _Quadricycle:
    """The quadricycle's `ModelParams` seen through `PredictionModel` (eqs 5-27, 35, 37)."""

    p: ModelParams
    n_states: int = N_STATES
    lag: Any = None  # the motor lag as a parameter (eq 27); None: p.motor_lag
    mass: Any = None  # the total mass as a parameter; None: p.mass_total

    @property
    def pure_delay(self) -> float:
        return self.p.pure_delay

    @property
    def torque_min(self) -> float:
        return self.p.torque_min

    @property
    def torque_max(self) -> float:
        return self.p.torque_max

    def derivative(self, x: Any, cmd: Any, w: Any, tan_beta: Any, torque_request: Any) -> Any:
        d = dynamics(x, cmd, w, tan_beta, self.p, self.mass)
        if self.lag is None:
            return d
        return ca.vertcat(d[:IX_TM], (cmd - x[IX_TM]) / self.lag,  # eq 27, lag a parameter
                          d[IX_TM + 1:])

    def accel(self, x: Any, torque_request: Any) -> Any:
        return body_accel(x, self.p, self.mass)

    def reference(self, torque_request: Any, v: Any) -> Any:
        p = self.p
        m_eq = p.mass_equivalent if self.mass is None else (
            p.mass_equivalent - p.mass_total + self.mass)
        return (p.drive_force(torque_request) - rolling_resistance(v, p, self.mass)
                - drag(v, p)) / m_eq  # eq 37


def _rk4(x: Any, cmd: Any, road0: Any, road1: Any, h: Any, model: PredictionModel,
         t_req: Any) -> Any:
    mid = 0.5 * (road0 + road1)

    def f(xx: Any, rd: Any) -> Any:
        return model.derivative(xx, cmd, rd[0:4], rd[4:8], t_req)

    k1 = f(x, road0)
    k2 = f(x + 0.5 * h * k1, mid)
    k3 = f(x + 0.5 * h * k2, mid)
    k4 = f(x + h * k3, road1)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass(frozen=True)
class Ocp:
    """Symbolic OCP: grid, model and layout; decision U, packed parameters P, residual
    and prediction.

    The residual and the predicted states are built on first use: the single-shooting
    graph takes seconds of SX construction (a minute in an emulated test VM), and the
    real-time controller, which runs the compact compiled functions of
    `nmpc.sensitivity`, needs only the grid and the layout.
    """

    grid: Grid
    params: Model
    layout: ParamLayout
    setup: _Setup = field(repr=False, compare=False)

    @property
    def u(self) -> ca.SX:
        """Decision: the correction of each control interval."""
        u: ca.SX = self.setup.u
        return u

    @property
    def p(self) -> ca.SX:
        """The packed parameters (`layout`)."""
        p: ca.SX = self.setup.p
        return p

    @property
    def residual(self) -> ca.SX:
        """The residual of eq 34 (J = |r|^2 / 2)."""
        return self._graph[0]

    @property
    def states(self) -> ca.SX:
        """Predicted states, N_STATES x n_nodes."""
        return self._graph[1]

    @property
    def accel(self) -> ca.SX:
        """Predicted body acceleration, 1 x n_nodes."""
        return self._graph[2]

    @functools.cached_property
    def prediction(self) -> ca.Function:
        """(U, P) -> (states, accel): the prediction of the whole horizon (built once)."""
        return ca.Function("quadgw_nmpc_predict", [self.u, self.p], [self.states, self.accel])

    @functools.cached_property
    def _graph(self) -> tuple[ca.SX, ca.SX, ca.SX]:
        return _shoot(self.setup)


@dataclass(frozen=True)
class _Setup:
    """What the residual's builders share: grid, layout, symbols and the inputs."""

    grid: Grid
    layout: ParamLayout
    u: Any
    p: Any
    model: PredictionModel
    steps: list[Any]  # each substep's length (the delay's from the parameters)
    inputs: Any  # the motor command of each control interval: pending, then T_req + u
    road: Any  # 8 x n_nodes
    settings: NmpcSettings


def _model_of(params: Model, p: Any, layout: ParamLayout) -> PredictionModel:
    """The prediction model, the motor lag and the total mass read from the packed
    parameters `p`."""
    return (_Quadricycle(params, lag=p[layout.motor_lag], mass=p[layout.mass])
            if isinstance(params, ModelParams) else params)


def _setup(settings: NmpcSettings, params: Model, sym: Any) -> _Setup:
    grid = make_grid(settings, params)
    layout = ParamLayout(grid.n_nodes, grid.n_pending,
                         N_STATES if isinstance(params, ModelParams) else params.n_states)
    u = sym.sym("u", grid.n_controls)
    p = sym.sym("p", layout.size)
    model = _model_of(params, p, layout)
    delay_h = p[layout.delay_h]
    steps = [delay_h[grid.sub_input[j]] / grid.delay_sub if j < grid.first_horizon_node
             else h for j, h in enumerate(grid.sub_h)]  # a delay interval: run-time length
    inputs = ca.vertcat(p[layout.pending], p[layout.torque_request] + u)
    road = ca.reshape(p[layout.preview], 8, grid.n_nodes)  # column k = node k
    return _Setup(grid, layout, u, p, model, steps, inputs, road, settings)


def _rows(st: _Setup, speed: list[Any], accel: list[Any], u_part: Any, prev: Any,
          a_ref: Any, v_ref0: Any) -> Any:
    """The residual of eq 34 from the nodes' speeds and accelerations; with their
    sensitivities to U instead (and `a_ref`, `v_ref0`, `prev` zero, `u_part` the
    identity), its Jacobian."""
    grid, p, lay = st.grid, st.p, st.layout
    sq = ca.sqrt(p[lay.weights])  # q_acc, q_terminal, r_du, r_u, q_speed
    t_delay = ca.sum1(p[lay.delay_h]) if grid.n_pending else 0.0
    times = grid.node_times - grid.node_times[grid.first_horizon_node]
    res = []
    for j in range(grid.first_horizon_node, grid.n_nodes - 1):
        res.append(sq[0] * math.sqrt(grid.sub_h[j]) * (accel[j] - a_ref))
    for j in range(grid.first_horizon_node + 1, grid.n_nodes):
        res.append(sq[4] * math.sqrt(grid.sub_h[j - 1])
                   * (speed[j] - v_ref0 - a_ref * (t_delay + float(times[j]))))
    res.append(sq[1] * (accel[-1] - a_ref))
    res.append(sq[2] * (u_part - ca.vertcat(prev, u_part[:-1, :])))
    res.append(sq[3] * u_part)
    return ca.vertcat(*res)


def lash_rate_row(torque: Any, command: Any, lag: Any, h: float, settings: NmpcSettings) -> Any:
    """The lash-zone rate residual of one horizon substep (not in the paper).

    sqrt(lash_rate_weight * h) * w(T_m) * dT_m/dt, with dT_m/dt = (command - T_m) / lag
    (eq 27) and w(T) = exp(-(T / lash_band_nm)^2 / 2): the motor torque's rate while it is
    near zero, where the drivetrain crosses its backlash. The rigid model of section 6.2
    cannot predict the jolt of a crossing; this term makes the controller cross seldom
    and slowly, as a drivability function limits the torque rate in the lash zone.
    """
    w = ca.exp(-0.5 * (torque / settings.lash_band_nm) ** 2)
    return math.sqrt(settings.lash_rate_weight * h) * w * (command - torque) / lag


def lash_substeps(st: _Setup) -> list[tuple[int, int, float]]:
    """(node j, control interval k, length h) of every horizon substep that has a lash-zone
    row: all of them on the quadricycle's model with `lash_rate_weight` > 0, else none."""
    if st.settings.lash_rate_weight <= 0.0 or not isinstance(st.model, _Quadricycle):
        return []
    grid = st.grid
    return [(j, grid.sub_input[j], grid.sub_h[j])
            for j in range(grid.first_horizon_node, grid.n_nodes - 1)]


def lash_rows(st: _Setup, states: list[Any]) -> list[Any]:
    """`lash_rate_row` of every `lash_substeps` entry, from the motor torque at the
    substep's start (`states`: one state vector per node)."""
    lag = st.p[st.layout.motor_lag]
    return [lash_rate_row(states[j][IX_TM], st.inputs[k], lag, h, st.settings)
            for j, k, h in lash_substeps(st)]


def build_ocp(settings: NmpcSettings, params: Model) -> Ocp:
    """Single-shooting residual of eq 34 as CasADi SX expressions (built on first use)."""
    st = _setup(settings, params, ca.SX)
    return Ocp(st.grid, params, st.layout, st)


def _shoot(st: _Setup) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Residual, states and accelerations of the single-shooting OCP (eqs 27-37)."""
    p, lay, grid, model = st.p, st.layout, st.grid, st.model
    x = p[lay.x0]
    t_req = p[lay.torque_request]
    a_ref = model.reference(t_req, x[0])  # eq 37
    states = [x]
    for j, hj in enumerate(st.steps):
        x = _rk4(x, st.inputs[grid.sub_input[j]], st.road[:, j], st.road[:, j + 1], hj, model,
                 t_req)
        states.append(x)
    accel = [model.accel(s, t_req) for s in states]
    res = _rows(st, [s[0] for s in states], accel, st.u, p[lay.prev_correction], a_ref,
                states[0][0] + p[lay.speed_offset])
    res = ca.vertcat(res, *lash_rows(st, states))
    return res, ca.horzcat(*states), ca.horzcat(*accel)


def weight_vector(settings: NmpcSettings) -> FloatArray:
    """The weights in the order of ParamLayout.weights."""
    return np.array([settings.q_acc, settings.q_terminal, settings.r_du, settings.r_u,
                     settings.q_speed])


def correction_bounds(torque_request: float, settings: NmpcSettings, params: Model,
                      ) -> tuple[float, float]:
    """Box of eq 38 intersected with +-corr_max; the correction box wins if they conflict.

    With `lash_margin` set, the total command also stays on the driver's side of zero
    torque (at most that far across it), so that the correction never takes the
    drivetrain through its backlash, which the rigid prediction model does not have.
    """
    c = settings.corr_max
    lo = min(max(params.torque_min - torque_request, -c), c)
    hi = min(max(params.torque_max - torque_request, -c), c)
    m = settings.lash_margin
    if m is not None:
        if torque_request <= 0.0:
            hi = max(min(hi, m - torque_request), lo)
        else:
            lo = min(max(lo, -m - torque_request), hi)
    return lo, hi


def shift_index(starts: FloatArray, dt: float) -> NDArray[np.intp]:
    """For each step of a piecewise-constant sequence, the old step that holds at its
    start + dt (the last one beyond the horizon): the warm start's shift."""
    idx = np.searchsorted(starts, starts + dt + 1e-9, side="right") - 1
    return np.minimum(idx, len(starts) - 1)


def shift_sequence(seq: FloatArray, starts: FloatArray, dt: float) -> FloatArray:
    """Warm start: the old piecewise-constant sequence read at each step start + dt."""
    return np.asarray(seq[shift_index(starts, dt)], dtype=np.float64)
