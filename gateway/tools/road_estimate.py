"""Road heights from a passive lap: the vertical dynamics of the car inverted per corner.

The car is the vertical part of the controller's prediction model (`nmpc.model.
ModelParams`): heave and pitch of the sprung mass, four hubs on linear spring-dampers
(seed eq 6 with eq 7 linearised), radial tyre springs on the effective road (eq 11). Per
corner the hub balance (eq 10) gives the tyre force from what the car measured, and the
tyre spring the effective road height under it:

    w = z_b,corner + travel + (m_u (a_b,corner + travel'') + k_z travel + c_z travel') / k_r

The body's corner motion is the double integral of its heave (the vertical specific
force, corrected for the pitch seen through gravity) and pitch acceleration (the pitch
balance of eq 5's suspension forces, the load transfer of the bushing forces at hub height
and the drive reaction), high-passed: there is no absolute vertical reference on the car,
so the height datum and the wavelengths longer than the survey's cut-off are not
observable and are left out of the result. The travels are differentiated in the frequency
domain (a wheel hop is near a sixth of the 100 Hz frame rate). Where the tyre force falls
near zero the tyre is airborne: its w there is only an upper bound of the road (`contact`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, sosfiltfilt

from nmpc.model import ModelParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class InversionTuning:
    """Filters of the inversion (Hz)."""

    travel_cutoff_hz: float = 35.0    # low-pass of the travels (centre of its taper)
    body_highpass_hz: float = 0.3     # high-pass of the body's integrated motion
    pitch_cutoff_hz: float = 2.0      # low-pass of the gravity-seen pitch estimate
    travel_noise_m: float = 0.2e-3    # 1 sigma, for the uncertainty
    contact_share: float = 0.2        # below this share of its static load a tyre is airborne
    accel_noise_m_s2: float = 0.02


@dataclass(frozen=True)
class CornerRoad:
    """Effective road under each tyre: (n, 4) arrays, FL, FR, RL, RR."""

    time: FloatArray
    w: FloatArray
    w_sigma: FloatArray
    contact: NDArray[np.bool_]  # the tyre on the road (an airborne wheel does not see it)


def corner_offsets(m: ModelParams) -> FloatArray:
    """Station of each tyre ahead of the centre of gravity (FL, FR, RL, RR)."""
    a, b = m.cg_to_front, m.wheelbase - m.cg_to_front
    return np.array([a, a, -b, -b])


def _per_corner(front: float, rear: float) -> FloatArray:
    return np.array([front, front, rear, rear])


def spectral_derivatives(x: FloatArray, dt: float, cutoff_hz: float
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """x (n, k) low-passed and its first two time derivatives, differentiated in the
    frequency domain (central differences of 100 Hz samples lose a quarter of a 15 Hz
    wheel hop's acceleration). The low-pass is flat to 0.75 `cutoff_hz` with a cosine
    taper to 1.25 `cutoff_hz` (at most the Nyquist frequency); the signal is mirrored at
    its ends so that it is continuous when taken as periodic."""
    n = x.shape[0]
    ext = np.concatenate([x, x[::-1]], axis=0)
    f = np.fft.rfftfreq(2 * n, dt)
    hi = min(1.25 * cutoff_hz, 0.5 / dt)
    lo = min(0.75 * cutoff_hz, 0.8 * hi)
    taper = np.clip((hi - f) / (hi - lo), 0.0, 1.0)
    gain = (np.sin(0.5 * np.pi * taper) ** 2)[:, None]
    spec = np.fft.rfft(ext, axis=0) * gain
    jw = (2j * np.pi * f)[:, None]
    out = [np.fft.irfft(spec * jw**p, 2 * n, axis=0)[:n] for p in range(3)]
    return out[0], out[1], out[2]


def invert_lap(time: FloatArray, travel_m: FloatArray, accel_vertical: FloatArray,
               accel_long: FloatArray, drive_torque: FloatArray, wheel_accel: FloatArray,
               m: ModelParams | None = None, tune: InversionTuning | None = None
               ) -> CornerRoad:
    """Effective road under each tyre from one lap (seed eqs 5-7, 10-11 inverted).

    `time` (n,) at a constant step (the travel frames), `travel_m` (n, 4) compression
    positive, `accel_vertical` / `accel_long` the body's specific forces (m/s^2, gravity
    in the vertical one), `drive_torque` the motor torque (N m), `wheel_accel` the
    front-left wheel's acceleration (m/s^2: with the longitudinal specific force it gives
    the pitch through gravity).
    """
    m = m or ModelParams()
    tune = tune or InversionTuning()
    dt = float(np.median(np.diff(time)))
    fs_hz = 1.0 / dt
    lx = corner_offsets(m)
    m_u = _per_corner(m.mass_unsprung_front, m.mass_unsprung_rear)
    m_s = m.mass_total - float(m_u.sum())
    kz = _per_corner(m.susp_stiffness_front, m.susp_stiffness_rear)
    cz = _per_corner(m.susp_damping_front, m.susp_damping_rear)
    kr = _per_corner(m.tyre_radial_stiffness_front, m.tyre_radial_stiffness_rear)
    trs, rate, acc_t = spectral_derivatives(travel_m, dt, tune.travel_cutoff_hz)
    f_s = kz * trs + cz * rate                                          # eqs 6-7
    h_arm = m.cg_height - 0.5 * (m.radius_front + m.radius_rear)
    pitch = sosfiltfilt(butter(2, tune.pitch_cutoff_hz, fs=fs_hz, output="sos"),
                        (accel_long - wheel_accel) / m.gravity)
    pitch_acc = (f_s @ lx + h_arm * m_s * (accel_long - m.gravity * pitch)
                 + m.gear_ratio * m.efficiency * drive_torque) / m.pitch_inertia
    heave_acc = accel_vertical + accel_long * pitch - m.gravity         # eq 5, measured
    hp = butter(2, tune.body_highpass_hz, btype="highpass", fs=fs_hz, output="sos")

    def double_integral(a: FloatArray) -> FloatArray:
        v = sosfiltfilt(hp, np.cumsum(a - np.mean(a)) * dt)
        return np.asarray(sosfiltfilt(hp, np.cumsum(v) * dt))

    z_b, theta = double_integral(heave_acc), double_integral(pitch_acc)
    acc_corner = heave_acc[:, None] + lx[None, :] * pitch_acc[:, None]
    z_corner = z_b[:, None] + lx[None, :] * theta[:, None]
    f_tyre = m_u * (acc_corner + acc_t) + f_s                           # eq 10
    fz0 = 0.5 * m.mass_total * m.gravity * np.array([*[m.cg_to_rear] * 2, *[m.cg_to_front] * 2]
                                                    ) / m.wheelbase
    defl = f_tyre / kr
    w = z_corner + trs + defl                                           # eq 11, flat road
    # eq 11 holds only with the tyre on the road: a lighter one (the filtered force, one
    # frame either side) is airborne and its w only an upper bound of the road
    air = f_tyre + fz0 < tune.contact_share * fz0
    # first-order uncertainty: travel noise through the tyre term and its derivatives
    gain = 1.0 + (kz + cz / dt * np.sqrt(2.0) + m_u * np.sqrt(6.0) / dt**2) / kr
    noise = tune.travel_noise_m * gain * np.sqrt(tune.travel_cutoff_hz * 2.0 * dt)
    sigma = np.broadcast_to(noise, w.shape) + 0.0 * w
    return CornerRoad(np.asarray(time, dtype=np.float64), w, sigma, ~air)
