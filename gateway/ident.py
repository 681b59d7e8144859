"""Powertrain identification: pure delay and first-order lag from the car's own CAN traffic.

The model is the paper's torque response (its Section 6.2, Fig. 25; eq 27 with a pure
delay): the motor torque follows the total command u (VCU torque request plus the
correction the inverter applied, each held for its 10 ms frame) after a pure delay D
through a first-order lag tau,

    dT/dt = (u(t - D) - T) / tau.

With D = n*dt + f (0 <= f < dt) and u held between samples, the exact sampled response is

    T[k+1] = a T[k] + c1 u[k-n-1] + c2 u[k-n],
    a = exp(-dt/tau), c2 = 1 - exp(-(dt-f)/tau), c1 = exp(-(dt-f)/tau) - a,

so D is a continuous parameter, resolved below the frame period (`simulate`).
Excitation is found where the command changes by more than `change_nm` within a few
frames (tip-ins, releases, the gateway's own corrections); a window whose command moves
less than `min_step_nm` is rejected (`find_events`). Each event is fitted alone by
output-error least squares from its measured first sample (`fit_event`); the 95 %
interval of each figure comes from the fit's Jacobian, the residual variance and the
residuals' lag-1 correlation (fewer independent samples). Events are combined by an
inverse-variance mean whose interval is widened to the spread between events
(`combine`). The same functions serve `quadgw identify` (offline) and the daemon
(`OnlineIdentifier`, which calls them on a rolling buffer of its own cycles).

SciPy is imported by the functions that use it, and by `OnlineIdentifier` when it is
built: a daemon without identification does not load it (most of a second at start-up),
and one with it loads it at start-up, not in the control loop.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gateway.common.schema import rng

FloatArray = NDArray[np.float64]
Z95 = 1.96


@dataclass(frozen=True)
class IdentSettings:
    """The `identification` config section: excitation, fit, and the online adaptation.

    The NMPC compensates delay = identified pure delay + `latency_s`, clipped to
    [`delay_min_s`, `delay_max_s`], changed by at most `rate_s_per_s` per second and
    only while the estimate passes the gate (at least `min_events` events, 95 % interval
    half-widths within `gate_delay_ci_s` and `gate_lag_ci_pct`); the lag likewise within
    [`lag_min_s`, `lag_max_s`] at `lag_rate_pct_per_s`.
    """

    enabled: bool = False
    adapt: bool = True
    state_file: str | None = None
    latency_s: float = field(default=0.03, metadata=rng(0.0, 0.5))
    delay_min_s: float = field(default=0.06, metadata=rng(0.0, 1.0))
    delay_max_s: float = field(default=0.2, metadata=rng(0.0, 1.0))
    lag_min_s: float = field(default=0.05, metadata=rng(0.001, 5.0))
    lag_max_s: float = field(default=0.5, metadata=rng(0.001, 5.0))
    rate_s_per_s: float = field(default=0.01, metadata=rng(0.0, 10.0))
    lag_rate_pct_per_s: float = field(default=10.0, metadata=rng(0.0, 1000.0))
    gate_delay_ci_s: float = field(default=0.005, metadata=rng(0.0, 1.0))
    gate_lag_ci_pct: float = field(default=10.0, metadata=rng(0.0, 1000.0))
    min_events: int = field(default=2, metadata=rng(1, 100))
    max_events: int = field(default=8, metadata=rng(1, 100))
    change_nm: float = field(default=2.0, metadata=rng(0.01, 100.0))
    change_span_s: float = field(default=0.03, metadata=rng(0.001, 1.0))
    min_step_nm: float = field(default=4.0, metadata=rng(0.01, 200.0))
    pre_s: float = field(default=0.05, metadata=rng(0.0, 1.0))
    post_s: float = field(default=0.8, metadata=rng(0.05, 5.0))
    max_delay_s: float = field(default=0.3, metadata=rng(0.01, 2.0))
    min_lag_s: float = field(default=0.01, metadata=rng(0.001, 5.0))
    max_lag_s: float = field(default=1.0, metadata=rng(0.001, 5.0))
    max_rmse_ratio: float = field(default=0.1, metadata=rng(0.0, 10.0))
    max_window_s: float = field(default=3.0, metadata=rng(0.5, 30.0))


@dataclass(frozen=True)
class Event:
    """A window of usable excitation: samples [k0, k1] of the series."""

    k0: int
    k1: int
    step_nm: float


@dataclass(frozen=True)
class EventFit:
    """One event's fit; `*_sd` are standard deviations."""

    t0: float
    delay_s: float
    lag_s: float
    delay_sd: float
    lag_sd: float
    rmse_nm: float
    step_nm: float
    n: int


@dataclass(frozen=True)
class Estimate:
    """Combined estimate with 95 % intervals (half-widths `*_ci_half`)."""

    delay_s: float
    lag_s: float
    delay_ci_half: float
    lag_ci_half: float
    events: int
    fit_rmse_nm: float

    @property
    def delay_ci(self) -> tuple[float, float]:
        return (self.delay_s - self.delay_ci_half, self.delay_s + self.delay_ci_half)

    @property
    def lag_ci(self) -> tuple[float, float]:
        return (self.lag_s - self.lag_ci_half, self.lag_s + self.lag_ci_half)


def simulate(u: FloatArray, y0: float, k0: int, k1: int, dt: float, delay: float,
             lag: float) -> FloatArray:
    """Model torque at samples k0..k1 from the measured T[k0] (eq 27 with a pure delay).

    `u[k]` holds over [t_k, t_k + dt); samples before k0 - n - 1 are not needed (earlier
    indices are clamped to 0).
    """
    n = math.floor(delay / dt + 1e-9)
    f = max(delay - n * dt, 0.0)
    a = math.exp(-dt / lag)
    e = math.exp(-(dt - f) / lag)
    c1, c2 = e - a, 1.0 - e
    k = np.arange(k0, k1)
    i2 = np.clip(k - n, 0, len(u) - 1)
    i1 = np.clip(k - n - 1, 0, len(u) - 1)
    v = c1 * u[i1] + c2 * u[i2]
    from scipy.signal import lfilter  # here, not at the top: see the module docstring

    s = lfilter([1.0], [1.0, -a], v)
    m = np.arange(1, k1 - k0 + 1)
    out = np.empty(k1 - k0 + 1)
    out[0] = y0
    out[1:] = a ** m * y0 + s
    return out


def find_events(u: FloatArray, settings: IdentSettings, dt: float, k_min: int = 0,
                ) -> list[Event]:
    """Windows of usable excitation in the command `u` (see the module docstring)."""
    s = settings
    span = max(1, round(s.change_span_s / dt))
    n_delay = math.ceil(s.max_delay_s / dt) + 1
    if len(u) <= span:
        return []
    d = np.zeros(len(u))
    d[span:] = np.abs(u[span:] - u[:-span])
    marks = np.flatnonzero(d > s.change_nm)
    pre, post = round(s.pre_s / dt), round(s.post_s / dt)
    longest = round(s.max_window_s / dt)
    events: list[Event] = []
    start = last = -1
    for m in [*list(marks), None]:
        if (m is not None and start >= 0 and m - span - pre <= last + post
                and m - start < longest):
            last = int(m)
            continue
        if start >= 0:  # close the group: to `post` after its last change, or the end
            k0 = max(start - span - pre, k_min, n_delay)
            k1 = min(last + post, len(u) - 1)
            if k1 - start >= post and k1 - k0 > post // 2:
                event = _event(u, k0, k1, n_delay, s)
                if event is not None:
                    events.append(event)
        if m is not None:
            start = last = int(m)
    return events


def _event(u: FloatArray, k0: int, k1: int, n_delay: int, s: IdentSettings) -> Event | None:
    """The window [k0, k1] as an event, or None if its command moves too little."""
    seg = u[max(k0 - n_delay, 0):k1 + 1]
    step = float(seg.max() - seg.min())
    return Event(k0, k1, step) if step >= s.min_step_nm else None


def _residual_sd(r: FloatArray, jac: FloatArray) -> FloatArray:
    """Standard deviations of the parameters, widened for correlated residuals."""
    n, p = jac.shape
    dof = max(n - p, 1)
    s2 = float(r @ r) / dof
    rho = 0.0
    if n > 3 and float(r @ r) > 0.0:
        rho = float(np.clip(np.dot(r[1:], r[:-1]) / float(r @ r), 0.0, 0.99))
    inflate = (1.0 + rho) / (1.0 - rho)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2 * inflate
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _initial_guess(u: FloatArray, y: FloatArray, ev: Event, s: IdentSettings, dt: float,
                   ) -> tuple[float, float]:
    """Start of the refinement: the best whole-sample delay of an equation-error fit
    T[k+1] = a T[k] + c1 u[k-n-1] + c2 u[k-n] (linear in a, c1, c2), its fraction from c2."""
    k = np.arange(ev.k0, ev.k1)
    target = y[k + 1]
    best = (math.inf, 0.1, 0.16)
    for n in range(int(s.max_delay_s / dt) + 1):
        a_mat = np.column_stack((y[k], u[np.maximum(k - n - 1, 0)], u[np.maximum(k - n, 0)]))
        coef, *_ = np.linalg.lstsq(a_mat, target, rcond=None)
        r = a_mat @ coef - target
        c = float(r @ r)
        if c < best[0] and 0.0 < coef[0] < 1.0:
            lag = -dt / math.log(coef[0])
            frac = dt + lag * math.log(min(max(1.0 - coef[2], 1e-9), 1.0))
            best = (c, n * dt + min(max(frac, 0.0), dt * 0.999), lag)
    return best[1], best[2]


def fit_event(t: FloatArray, u: FloatArray, y: FloatArray, ev: Event,
              settings: IdentSettings, dt: float, start: tuple[float, float] | None = None,
              ) -> EventFit | None:
    """Least-squares delay and lag of one event; None when the fit is not usable."""
    s = settings
    yy = y[ev.k0:ev.k1 + 1]
    if float(np.ptp(yy)) < 0.25 * ev.step_nm:  # the torque did not follow the command
        return None
    x0 = start if start is not None else _initial_guess(u, y, ev, s, dt)
    lo, hi = (0.0, s.min_lag_s), (s.max_delay_s, s.max_lag_s)
    x0 = (min(max(x0[0], lo[0]), hi[0]), min(max(x0[1], lo[1] * 1.01), hi[1] * 0.99))

    def res(p: FloatArray) -> FloatArray:
        return simulate(u, float(yy[0]), ev.k0, ev.k1, dt, float(p[0]), float(p[1])) - yy

    from scipy.optimize import least_squares  # see the module docstring

    sol = least_squares(res, np.array(x0), bounds=(lo, hi), diff_step=1e-4, x_scale=(0.01, 0.01),
                        xtol=1e-10, ftol=1e-10)
    r = np.asarray(sol.fun, dtype=float)
    rmse = float(np.sqrt(np.mean(r * r)))
    if not sol.success or rmse > s.max_rmse_ratio * ev.step_nm:
        return None
    sd = _residual_sd(r, np.asarray(sol.jac, dtype=float))
    return EventFit(float(t[ev.k0]), float(sol.x[0]), float(sol.x[1]), float(sd[0]),
                    float(sd[1]), rmse, ev.step_nm, len(yy))


def combine(fits: list[EventFit]) -> Estimate | None:
    """Inverse-variance mean of the events' figures; the 95 % interval is widened to the
    spread between events when there are several. None without a fit."""
    if not fits:
        return None

    def mean_ci(x: FloatArray, sd: FloatArray) -> tuple[float, float]:
        w = 1.0 / np.maximum(sd, 1e-6) ** 2
        m = float(np.sum(w * x) / np.sum(w))
        half = Z95 * math.sqrt(1.0 / float(np.sum(w)))
        if len(x) > 1:
            spread = float(np.sqrt(np.sum(w * (x - m) ** 2) / np.sum(w) * len(x) / (len(x) - 1)))
            half = max(half, Z95 * spread / math.sqrt(len(x)))
        return m, half

    d, dh = mean_ci(np.array([f.delay_s for f in fits]), np.array([f.delay_sd for f in fits]))
    g, gh = mean_ci(np.array([f.lag_s for f in fits]), np.array([f.lag_sd for f in fits]))
    n = np.array([f.n for f in fits], dtype=float)
    rmse = float(np.sqrt(np.sum(n * np.array([f.rmse_nm for f in fits]) ** 2) / np.sum(n)))
    return Estimate(d, g, dh, gh, len(fits), rmse)


def identify(t: FloatArray, u: FloatArray, y: FloatArray, settings: IdentSettings, dt: float,
             ) -> tuple[Estimate | None, list[Event], list[EventFit]]:
    """Offline: every event of a uniformly sampled series, fitted and combined."""
    events = find_events(u, settings, dt)
    fits = [f for ev in events if (f := fit_event(t, u, y, ev, settings, dt)) is not None]
    return combine(fits), events, fits


def rmse_with(u: FloatArray, y: FloatArray, events: list[Event], dt: float, delay: float,
              lag: float) -> float:
    """Rms error of the model with (delay, lag) over the events' samples."""
    err = [simulate(u, float(y[e.k0]), e.k0, e.k1, dt, delay, lag) - y[e.k0:e.k1 + 1]
           for e in events]
    if not err:
        return math.nan
    r = np.concatenate(err)
    return float(np.sqrt(np.mean(r * r)))


class OnlineIdentifier:
    """The estimator on live cycles: a rolling buffer, an event fitted once it has ended
    (`post_s` without a change) or has lasted `max_window_s`.

    `add(t, u, y)` takes one cycle's total command and measured torque and returns a new
    `Estimate` when an event has just been fitted (else None); `gap()` drops the buffer
    (missing or stale inputs). At most one event fit per call.
    """

    def __init__(self, settings: IdentSettings, dt: float) -> None:
        import scipy.optimize  # loaded now, not in the control loop
        import scipy.signal  # noqa: F401

        self.s, self.dt = settings, dt
        size = round((settings.max_window_s + settings.max_delay_s + settings.pre_s
                      + settings.change_span_s) / dt) + 10  # the longest window and its past
        self._t: deque[float] = deque(maxlen=size)
        self._u: deque[float] = deque(maxlen=size)
        self._y: deque[float] = deque(maxlen=size)
        self.fits: deque[EventFit] = deque(maxlen=settings.max_events)
        self.estimate: Estimate | None = None
        self.rejected = 0
        self._span = max(1, round(settings.change_span_s / dt))
        self._post = round(settings.post_s / dt)
        self._longest = round(settings.max_window_s / dt)
        self._since_change = -1  # samples since the last change (-1: no open event)
        self._open_age = 0

    def gap(self) -> None:
        """Inputs missing: forget the buffer and any open event."""
        self._t.clear()
        self._u.clear()
        self._y.clear()
        self._since_change = -1

    def add(self, t: float, u: float, y: float) -> Estimate | None:
        """One cycle's sample; a new combined estimate when an event was just fitted."""
        if self._t and abs(t - self._t[-1] - self.dt) > 0.5 * self.dt:
            self.gap()
        self._t.append(t)
        self._u.append(u)
        self._y.append(y)
        n = len(self._u)
        if n > self._span and abs(u - self._u[n - 1 - self._span]) > self.s.change_nm:
            if self._since_change < 0:
                self._open_age = 0
            self._since_change = 0
        elif self._since_change >= 0:
            self._since_change += 1
        if self._since_change < 0:
            return None
        self._open_age += 1
        if self._since_change < self._post and self._open_age < self._longest:
            return None
        age, self._since_change, self._open_age = self._open_age, -1, 0
        return self._fit_last(age)

    def _fit_last(self, age: int) -> Estimate | None:
        """Fit the window from `age` samples (plus the change span and `pre_s`) back."""
        t, u, y = (np.fromiter(q, dtype=float) for q in (self._t, self._u, self._y))
        n_delay = math.ceil(self.s.max_delay_s / self.dt) + 1
        k0 = max(len(u) - 1 - age - self._span - round(self.s.pre_s / self.dt), n_delay)
        event = _event(u, k0, len(u) - 1, n_delay, self.s) if len(u) - 1 - k0 > 2 else None
        if event is None:
            self.rejected += 1
            return None
        start = ((self.estimate.delay_s, self.estimate.lag_s) if self.estimate is not None
                 else None)
        fit = fit_event(t, u, y, event, self.s, self.dt, start)
        if fit is None:
            self.rejected += 1
            return None
        self.fits.append(fit)
        self.estimate = combine(list(self.fits))
        return self.estimate
