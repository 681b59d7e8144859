"""Road profiles per wheel track and the two-cam tandem elliptical enveloping model.

Profiles (left and right track heights against station, metres):
- `bump`: a flat-topped speed bump with raised-cosine ramps (the seed's Section 6.3 test,
  3 cm high and 25 cm long: 7.5 cm ramps and a 10 cm plateau is our choice of shape);
- `step`: a height step (the seed's scenario 1, 20 mm), on one or both tracks, optionally
  shifted on the right track (the seed's Delta x_r);
- `iso8608`: a random road of an ISO 8608 class, displacement PSD
  G_d(n) = G_d(n0) (n / n0)^-w with n0 = 0.1 cycles/m and waviness w = 2, synthesised with
  random phases from a seeded generator; the right track is partially coherent with the left
  through gamma(n) = exp(-k n B) (B the track width; k = 0 gives identical tracks and a
  large k independent ones): a simplified fit of the isotropic-road behaviour, in which long
  waves are common to both tracks and waves shorter than about the track width are not;
- `from_csv`: a file of `station, left height, right height` rows.

`envelope` is the geometric tyre filter of Schmeitz's tandem model with elliptical cams
(seed eqs 1-4); `EffectiveRoad` precomputes it once per track on a fine grid and samples it
for the four wheels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.common.envelope import EnvelopeParams, envelope
from gateway.common.schema import ConfigError

FloatArray = NDArray[np.float64]

ISO8608_N0 = 0.1  # reference spatial frequency, cycles/m
ISO8608_GD_N0 = {  # geometric mean of each class, m^3 (ISO 8608:2016, Table 2)
    "A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6,
    "E": 4096e-6, "F": 16384e-6, "G": 65536e-6, "H": 262144e-6,
}
CORNER_TRACK = (0, 1, 0, 1)  # FL, FR, RL, RR run on the left, right, left, right tracks


@dataclass(frozen=True, eq=False)
class RoadProfile:
    """Raw road heights of the left and right wheel tracks (increasing stations)."""

    station: FloatArray
    left: FloatArray
    right: FloatArray

    def __post_init__(self) -> None:
        for name in ("station", "left", "right"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not (self.station.ndim == 1 and self.station.size >= 2
                and self.left.shape == self.station.shape == self.right.shape):
            raise ValueError("road profile: station, left and right must be 1-D, equal length")
        if np.any(np.diff(self.station) <= 0.0):
            raise ValueError("road profile: stations must increase strictly")
        if not (np.all(np.isfinite(self.left)) and np.all(np.isfinite(self.right))):
            raise ValueError("road profile: heights must be finite")

    def heights(self, station: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right heights at `station` (linear, held at the ends)."""
        s = np.asarray(station, dtype=np.float64)
        return (np.interp(s, self.station, self.left), np.interp(s, self.station, self.right))


def _grid(length_m: float, spacing_m: float) -> FloatArray:
    if not (length_m > 0.0 and spacing_m > 0.0):
        raise ValueError(f"road: length and spacing must be positive ({length_m}, {spacing_m})")
    return np.arange(math.floor(length_m / spacing_m + 1e-9) + 1, dtype=np.float64) * spacing_m


def _sides(sides: str, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    zero = np.zeros_like(z)
    if sides == "both":
        return z, z.copy()
    if sides == "left":
        return z, zero
    if sides == "right":
        return zero, z
    raise ValueError(f"road: sides must be 'both', 'left' or 'right', got {sides!r}")


def flat(length_m: float, spacing_m: float) -> RoadProfile:
    """A perfectly flat road."""
    s = _grid(length_m, spacing_m)
    return RoadProfile(s, np.zeros_like(s), np.zeros_like(s))


def bump_shape(s: FloatArray, start_m: float, height_m: float, length_m: float,
               ramp_m: float) -> FloatArray:
    """Flat-topped bump: raised-cosine ramps of `ramp_m`, total base length `length_m`."""
    if not 0.0 < 2.0 * ramp_m <= length_m:
        raise ValueError(f"bump: need 0 < 2*ramp_m <= length_m ({ramp_m}, {length_m})")
    u = s - start_m
    up = np.clip(u / ramp_m, 0.0, 1.0)
    down = np.clip((length_m - u) / ramp_m, 0.0, 1.0)
    return height_m * 0.5 * (1.0 - np.cos(np.pi * np.minimum(up, down)))


def bump(length_m: float, spacing_m: float, start_m: float, height_m: float,
         bump_length_m: float, ramp_m: float, sides: str = "both",
         offset_m: float = 0.0) -> RoadProfile:
    """Speed bump starting at `start_m` (right track shifted by `offset_m`)."""
    s = _grid(length_m, spacing_m)
    zl = bump_shape(s, start_m, height_m, bump_length_m, ramp_m)
    zr = bump_shape(s, start_m + offset_m, height_m, bump_length_m, ramp_m)
    left, _ = _sides(sides, zl)
    _, right = _sides(sides, zr)
    return RoadProfile(s, left, right)


def step(length_m: float, spacing_m: float, start_m: float, height_m: float,
         sides: str = "both", offset_m: float = 0.0) -> RoadProfile:
    """Ideal height step at `start_m` (right track at `start_m + offset_m`)."""
    s = _grid(length_m, spacing_m)
    zl = np.where(s >= start_m, height_m, 0.0)
    zr = np.where(s >= start_m + offset_m, height_m, 0.0)
    left, _ = _sides(sides, zl)
    _, right = _sides(sides, zr)
    return RoadProfile(s, left, right)


def iso8608(length_m: float, spacing_m: float, road_class: str, seed: int,
            n_min: float, n_max: float, track_m: float, coherence_decay: float,
            waviness: float = 2.0, fade_in_m: float = 0.0) -> RoadProfile:
    """Random road of ISO 8608 class `road_class` (A-H), band [n_min, n_max] cycles/m.

    Each frequency bin k carries amplitude sqrt(2 G_d(n_k) dn) and a uniform random phase
    (the left track's PSD is exact); the right track mixes the left phasor and an
    independent one with weights gamma and sqrt(1 - gamma^2). The first `fade_in_m` metres
    are faded in with a raised cosine so that the vehicle starts on level ground.
    """
    if road_class not in ISO8608_GD_N0:
        raise ValueError(f"iso8608: unknown class {road_class!r}")
    if not 0.0 < n_min < n_max:
        raise ValueError(f"iso8608: need 0 < n_min < n_max ({n_min}, {n_max})")
    s = _grid(length_m, spacing_m)
    n = s.size
    rng = np.random.default_rng(seed)
    freqs = np.fft.rfftfreq(n, d=spacing_m)
    dn = freqs[1] - freqs[0]
    band = (freqs >= n_min) & (freqs <= min(n_max, 0.5 / spacing_m))
    gd = np.zeros_like(freqs)
    gd[band] = ISO8608_GD_N0[road_class] * (freqs[band] / ISO8608_N0) ** (-waviness)
    amp = np.sqrt(2.0 * gd * dn)
    u_left = np.exp(2j * np.pi * rng.random(freqs.size))
    u_other = np.exp(2j * np.pi * rng.random(freqs.size))
    gamma = np.exp(-coherence_decay * freqs * track_m)
    u_right = gamma * u_left + np.sqrt(1.0 - gamma**2) * u_other
    left = np.fft.irfft(0.5 * n * amp * u_left, n=n)
    right = np.fft.irfft(0.5 * n * amp * u_right, n=n)
    if fade_in_m > 0.0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.clip(s / fade_in_m, 0.0, 1.0)))
        left, right = left * ramp, right * ramp
    return RoadProfile(s, left, right)


def from_csv(path: str | Path, spacing_m: float | None = None) -> RoadProfile:
    """Read `station, left height, right height` rows (metres; '#' comments and one header
    line allowed); resample to `spacing_m` if given."""
    src = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ConfigError(src, "", f"a readable road CSV ({exc.strerror})") from exc
    rows: list[tuple[float, float, float]] = []
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            values = [float(c) for c in cells]
        except ValueError as exc:
            if not rows and lineno == _first_content_line(lines):
                continue  # the column header
            raise ConfigError(src, f"line {lineno}", "three numbers", line) from exc
        if len(values) != 3:
            raise ConfigError(src, f"line {lineno}", "three values: station,left,right", line)
        rows.append((values[0], values[1], values[2]))
    if len(rows) < 2:
        raise ConfigError(src, "", "at least two rows of station,left,right")
    data = np.array(rows)
    try:
        prof = RoadProfile(data[:, 0], data[:, 1], data[:, 2])
    except ValueError as exc:
        raise ConfigError(src, "", str(exc).replace("road profile: ", "")) from exc
    if spacing_m is None:
        return prof
    s = prof.station[0] + _grid(float(prof.station[-1] - prof.station[0]), spacing_m)
    zl, zr = prof.heights(s)
    return RoadProfile(s, zl, zr)


def _first_content_line(lines: list[str]) -> int:
    for lineno, raw in enumerate(lines, start=1):
        if raw.strip() and not raw.strip().startswith("#"):
            return lineno
    return 0


class EffectiveRoad:
    """The enveloped left and right tracks on a uniform grid, sampled per wheel."""

    def __init__(self, profile: RoadProfile, params: EnvelopeParams, margin_m: float = 5.0):
        dx = params.grid_m
        lo = float(profile.station[0]) - margin_m
        hi = float(profile.station[-1]) + margin_m
        self.x0, self.dx = lo, dx
        self.station = lo + np.arange(math.ceil((hi - lo) / dx) + 1) * dx
        w = np.empty((2, self.station.size))
        tb = np.empty_like(w)
        for track, z in enumerate((profile.left, profile.right)):
            raw = np.interp(self.station, profile.station, z)
            w[track], tb[track] = envelope(self.station, raw, params)
        self.w, self.tan_beta = w, tb
        n = self.station.size
        self._table = (w + 1j * tb).ravel()  # one gather fetches both quantities
        self._offset = (np.array(CORNER_TRACK) * n)[:, None]
        self._last = n - 2

    def sample(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """w and tan(beta) for wheel stations `x` of shape (4, m), corners FL, FR, RL, RR."""
        out = np.empty((8, x.shape[1]))
        self.sample_into(x, out)
        return out[:4], out[4:]

    def sample_into(self, x: FloatArray, out: FloatArray) -> None:
        """Write w into out[0:4] and tan(beta) into out[4:8] for wheel stations x (4, m)."""
        pos = (x - self.x0) * (1.0 / self.dx)
        i = pos.astype(np.int64)
        np.maximum(i, 0, out=i)
        np.minimum(i, self._last, out=i)
        f = pos - i
        np.maximum(f, 0.0, out=f)
        np.minimum(f, 1.0, out=f)
        self._gather(i, f, out)

    def sample_path_into(self, start: FloatArray, speed: FloatArray, tau: FloatArray,
                         out: FloatArray) -> None:
        """As `sample_into` for the straight paths start + speed * tau (one per corner):
        the range check is done on the path ends only (cheaper than per sample)."""
        p0 = (start - self.x0) * (1.0 / self.dx)
        dp = speed * (1.0 / self.dx)
        span = dp * float(tau[-1])
        # the range check in floats (four corners: numpy's reductions cost more than this)
        lo, hi = min(p0.tolist()), max((p0 + span).tolist())
        if lo < 0.0 or hi > self._last or min(span.tolist()) < 0.0:
            self.sample_into(start[:, None] + speed[:, None] * tau[None, :], out)
            return
        pos = p0[:, None] + dp[:, None] * tau[None, :]
        i = pos.astype(np.int64)
        self._gather(i, pos - i, out)

    def _gather(self, i: NDArray[np.int64], f: FloatArray, out: FloatArray) -> None:
        j = i + self._offset
        v0 = self._table.take(j)
        v = v0 + f * (self._table.take(j + 1) - v0)
        out[:4] = v.real
        out[4:] = v.imag
