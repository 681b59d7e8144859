"""The virtual plant as CAN nodes: VCU, inverter, wheel-speed, suspension, IMU and GPS.

`PlantNode.step_to(t)` advances simulated time in steps of `integration.step_s`: each step
drains the received frames (`bus.recv(0)`) into the inverter, takes the driver's request
(VCU), forms the inverter's delayed command, integrates the vehicle, updates the sensors
and sends every frame due at the new time, stamped with simulated time. The transmit
schedule is the message table's: every message whose DBC sender is a plant node, at its
DBC period. The node knows nothing of the controller.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from gateway.common.codec import Codec
from gateway.common.e2e import next_counter
from gateway.common.log import RateLimitedLog
from gateway.common.messages import MessageSpec
from gateway.common.schema import ConfigError
from sim import vehicle as veh
from sim.inverter import Inverter
from sim.params import PlantParams
from sim.road import EffectiveRoad
from sim.scenario import Scenario, driver_start, driver_step
from sim.sensors import Gps, GpsSample, WheelSpeedSensors, imu_accel, suspension_travel_mm

PLANT_NODES = ("VCU", "INV", "WSS", "SUSP", "VBOX", "IMU")
_LOG = logging.getLogger("quadgw.plant")
_PAYLOAD_CACHE = 4096
# the signal names of the wheel-speed and suspension frames, corner by corner
_WSS = tuple(f"WheelSpeed{c}" for c in veh.CORNERS)
_SUSP = tuple(f"SuspTravel{c}" for c in veh.CORNERS)

FloatArray = NDArray[np.float64]
_LOG_FIELDS = ("time", "accel", "torque_command", "torque_request", "correction_applied",
               "comfort_enable")  # per-step record: these, then the full state vector


@dataclass(frozen=True, eq=False)
class Truth:
    """True plant states, one row per step (SI units; travel compression positive)."""

    time: FloatArray
    station: FloatArray
    speed: FloatArray
    accel: FloatArray
    pitch: FloatArray
    heave: FloatArray
    torque_applied: FloatArray
    torque_command: FloatArray
    torque_request: FloatArray
    correction_applied: FloatArray
    comfort_enable: FloatArray
    susp_travel: FloatArray
    wheel_speed: FloatArray
    state: FloatArray  # the full state vector per step (layout: sim/vehicle.py)


class _SinkBus(can.BusABC):
    """A bus that drops what is sent and never receives (the plant's warm-up)."""

    def __init__(self) -> None:
        super().__init__(channel="sink")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


class PlantNode:
    """The quadricycle behind the bus, advanced in simulated time."""

    def __init__(self, params: PlantParams, scenario: Scenario, bus: can.BusABC, seed: int = 0,
                 *, codec: Codec | None = None, cache_dir: Path | None = None) -> None:
        self.params, self.scenario, self.bus = params, scenario, bus
        self.codec = codec or Codec()
        self.dt = params.integration.step_s
        self.specs = self._schedule()
        self._builders: dict[str, Callable[[], dict[str, float]]] = {
            "VCU_TorqueRequest": self._vcu, "INV_Feedback": self._inv,
            "WheelSpeeds": self._wss, "SuspensionTravel": self._susp, "IMU_Accel": self._imu,
            "VBOX_1": self._vbox1, "VBOX_2": self._vbox2, "VBOX_RTK_LAT": self._rtk_lat,
            "VBOX_RTK_LON": self._rtk_lon, "VBOX_TIME": self._vbox_time}
        missing = [s.name for s in self.specs if s.name not in self._builders]
        if missing:
            raise ValueError(f"plant: no signal source for DBC message(s) {missing}")
        n = params.integration.substeps
        self._sub_t: FloatArray = np.arange(n, dtype=np.float64) * (self.dt / n)
        self._sub_offsets = tuple(self._sub_t.tolist())
        self._edge_t: FloatArray = np.arange(n + 1, dtype=np.float64) * (self.dt / n)
        self._angles: FloatArray = np.zeros((4, n + 1))
        self._gps_period = min((s.period_s for s in self.specs if "VBOX" in s.senders),
                               default=self.dt)
        self._rlog = RateLimitedLog(_LOG)
        self.vehicle = veh.Vehicle(params, EffectiveRoad(scenario.road, params.envelope),
                                   np.zeros(veh.N_STATES), cache_dir=cache_dir)
        self.send_errors = 0
        self.recv_errors = 0
        self.frames_sent = 0
        self._tx_counter: dict[str, int] = {}
        self._payloads: dict[tuple[object, ...], bytes] = {}
        self.reset(seed)

    def reset(self, seed: int = 0) -> None:
        """Restart the scenario at t = 0 (the compiled model and the codec are kept)."""
        params, scenario = self.params, self.scenario
        self.rng = np.random.default_rng(seed)
        v0 = scenario.initial_speed_m_s
        self.driver = driver_start(scenario.driver, v0)
        self.driver, self.request, self.comfort = driver_step(
            scenario.driver, self.driver, 0.0, v0, scenario.start_station_m)
        x0 = veh.initial_state(params, scenario.start_station_m, v0, self.request)
        self.vehicle.reset(x0)
        self.inverter = Inverter(params, self.codec, self.request)
        sp = params.sensors
        self.wheels = WheelSpeedSensors(sp.wheel_speed, self.rng, x0[veh.ANGLE:veh.ANGLE + 4],
                                        0.0, x0[veh.OMEGA:veh.OMEGA + 4])
        self.gps = Gps(sp.gps, scenario.route, self.rng, self._gps_period)
        self.gps.record(0.0, float(x0[veh.XB]), v0)
        self.wheel_speed: list[float] = x0[veh.OMEGA:veh.OMEGA + 4].tolist()
        self.t = 0.0
        self.k = 0
        self._started = False
        self._gps_cache: tuple[int, GpsSample] | None = None
        self._rows = np.empty((1024, len(_LOG_FIELDS) + veh.N_STATES))
        self._n_rows = 0
        self._truth: Truth | None = None

    def warm_up(self, steps: int = 20, seed: int = 0) -> None:
        """Run `steps` steps with every frame dropped, then restart the scenario (`reset`).

        The first run of each code path allocates, and on a slow or emulated CPU it costs
        tens of milliseconds: a real-time run does that before its clock starts. The bus
        sees nothing, and the run that follows is the same as without the warm-up.
        """
        bus, counters, sent = self.bus, dict(self._tx_counter), self.frames_sent
        self.bus = _SinkBus()
        try:
            self.step_to(steps * self.dt)
        finally:
            self.bus, self._tx_counter, self.frames_sent = bus, counters, sent
            self.reset(seed)

    # ---- schedule -------------------------------------------------------------------
    def _schedule(self) -> list[MessageSpec]:
        out: list[tuple[MessageSpec, int]] = []
        seen: set[str] = set()
        for node in PLANT_NODES:
            for spec in self.codec.table.sent_by(node):
                if spec.name in seen or spec.period_s <= 0.0:
                    continue
                every = round(spec.period_s / self.dt)
                if every < 1 or abs(every * self.dt - spec.period_s) > 1e-9:
                    raise ValueError(f"plant: period of {spec.name} ({spec.period_s} s) is not "
                                     f"a multiple of the plant step {self.dt} s")
                seen.add(spec.name)
                out.append((spec, every))
        out.sort(key=lambda se: se[0].frame_id)
        cycle = math.lcm(*(every for _, every in out)) if out else 1
        self._due = [[spec for spec, every in out if k % every == 0] for k in range(cycle)]
        return [spec for spec, _ in out]

    # ---- stepping -------------------------------------------------------------------
    def step_to(self, t: float) -> None:
        """Advance simulated time to `t` (whole steps), sending the frames that fall due."""
        if not self._started:
            self._started = True
            self._emit()
        while self.t < t - 1e-9:
            self._step()

    def _step(self) -> None:
        now = self.t
        try:
            while (msg := self.bus.recv(0)) is not None:
                self.inverter.on_frame(msg, now)
        except can.CanOperationError as exc:  # e.g. ENETDOWN: keep simulating
            self.recv_errors += 1
            self._rlog.warning("recv", "receive failed", error=str(exc),
                               count=self.recv_errors)
        self.inverter.update(self.request, now)
        angles = self._angles  # the wheels' angles at the step's start, then after each substep
        angles[:, 0] = self.vehicle.x[veh.ANGLE:veh.ANGLE + 4]
        self.vehicle.step(self.inverter.delayed(self._sub_offsets))
        self.k += 1
        self.t = round(self.k * self.dt, 9)
        x = self.vehicle.x
        angles[:, 1:] = self.vehicle.traj[veh.ANGLE:veh.ANGLE + 4]
        self.wheel_speed = self.wheels.update(now + self._edge_t, angles)
        self.gps.record(self.t, float(x[veh.XB]), float(x[veh.VXB]))
        self._check_on_route(float(x[veh.XB]))
        self._record(x)
        self.driver, self.request, self.comfort = driver_step(
            self.scenario.driver, self.driver, self.t, float(x[veh.VXB]), float(x[veh.XB]))
        self._emit()

    def _check_on_route(self, station: float) -> None:
        """A drive that leaves its surveyed route (front axle past the end) is an error of
        the scenario: the GPS, the road and the preview have nothing there."""
        end = float(self.scenario.route.station[-1])
        if station + self.params.geometry.cg_to_front_m > end:
            raise ConfigError(self.scenario.source, "route.length_m",
                              f"a route longer than the drive (the car reaches its end, "
                              f"{end:g} m, at t = {self.t:.2f} s of duration_s "
                              f"{self.scenario.duration_s:g} s)")

    def _record(self, x: FloatArray) -> None:
        if self._n_rows == self._rows.shape[0]:
            self._rows = np.concatenate((self._rows, np.empty_like(self._rows)))
        row = self._rows[self._n_rows]
        inv = self.inverter
        row[:6] = (self.t, self.vehicle.accel[0], inv.command, self.request, inv.applied,
                   self.comfort)
        row[6:] = x
        self._n_rows += 1
        self._truth = None

    def _emit(self) -> None:
        for spec in self._due[self.k % len(self._due)]:
            name = spec.name
            values = self._builders[name]()  # held to the DBC ranges as they are packed
            if spec.protected:
                msg = self._protected(spec, values)
            else:
                msg = self.codec.encode_saturated(name, values, self.t)
            try:
                self.bus.send(msg)
                self.frames_sent += 1
            except can.CanOperationError as exc:
                self.send_errors += 1
                self._rlog.warning("send", "send failed, frame dropped", frame=spec.name,
                                   error=str(exc), count=self.send_errors)

    def _protected(self, spec: MessageSpec, values: dict[str, float]) -> can.Message:
        """Encode through the codec (counter + CRC), our own alive-counter sequence; the
        payloads of unchanged values repeat every counter cycle and are reused."""
        last = self._tx_counter.get(spec.name)
        counter = 0 if last is None else next_counter(last)
        self._tx_counter[spec.name] = counter
        key = (spec.name, counter, *values.values())
        data = self._payloads.get(key)
        if data is None:
            msg = self.codec.encode_saturated(spec.name, values, self.t, counter)
            if len(self._payloads) > _PAYLOAD_CACHE:
                self._payloads.clear()
            self._payloads[key] = bytes(msg.data)
            return msg
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False,
                           timestamp=self.t, dlc=spec.dlc)

    @property
    def truth(self) -> Truth:
        """All true states so far (arrays, one row per step)."""
        if self._truth is None:
            data = self._rows[:self._n_rows]
            log = {name: data[:, i].copy() for i, name in enumerate(_LOG_FIELDS)}
            x = data[:, len(_LOG_FIELDS):]
            lx = self.vehicle.consts.lx
            travel = x[:, veh.ZU:veh.ZU + 4] - (x[:, [veh.ZB]] + x[:, [veh.PITCH]] * lx)
            self._truth = Truth(
                **log, station=x[:, veh.XB].copy(), speed=x[:, veh.VXB].copy(),
                pitch=x[:, veh.PITCH].copy(), heave=x[:, veh.ZB].copy(),
                torque_applied=x[:, veh.TM].copy(), susp_travel=travel,
                wheel_speed=x[:, veh.OMEGA:veh.OMEGA + 4].copy(), state=x.copy())
        return self._truth

    # ---- signal sources -------------------------------------------------------------
    def _vcu(self) -> dict[str, float]:
        return {"ComfortEnable": float(self.comfort), "TorqueRequest": self.request}

    def _inv(self) -> dict[str, float]:
        x = self.vehicle.x
        speed = self.params.drivetrain.gear_ratio * float(x[veh.OM_DF])
        torque = float(x[veh.TM])
        return {"InverterState": float(self.inverter.state(speed)),
                "CorrectionApplied": float(self.inverter.applied),
                "TorqueActual": torque, "MotorSpeed": speed}

    def _wss(self) -> dict[str, float]:
        return dict(zip(_WSS, self.wheel_speed, strict=True))

    def _susp(self) -> dict[str, float]:
        mm = suspension_travel_mm(self.vehicle.suspension_travel(),
                                  self.params.sensors.suspension.noise_mm, self.rng)
        return dict(zip(_SUSP, mm, strict=True))

    def _imu(self) -> dict[str, float]:
        x, acc = self.vehicle.x, self.vehicle.accel
        fx, fy, fz = imu_accel(float(acc[0]), float(acc[1]), float(x[veh.PITCH]),
                               self.params.sensors.imu, self.params.resistance.gravity_m_s2,
                               self.rng)
        return {"AccelLongitudinal": fx, "AccelLateral": fy, "AccelVertical": fz}

    def _fix(self) -> GpsSample:
        if self._gps_cache is None or self._gps_cache[0] != self.k:
            self._gps_cache = (self.k, self.gps.sample(self.t))
        return self._gps_cache[1]

    def _vbox1(self) -> dict[str, float]:
        f = self._fix()
        return {"Satellites": float(f.satellites), "TimeSinceMidnight": f.time_since_midnight_s,
                "Latitude": f.lat_min}

    def _vbox2(self) -> dict[str, float]:
        f = self._fix()
        return {"Longitude": f.lon_min, "Speed": f.speed_kn, "Heading": f.heading_deg}

    def _rtk_lat(self) -> dict[str, float]:
        f = self._fix()
        return {"LatitudeRTK": f.lat_min, "PositionQuality": float(f.position_quality),
                "SolutionType": float(f.solution_type)}

    def _rtk_lon(self) -> dict[str, float]:
        f = self._fix()
        return {"LongitudeRTK": f.lon_min, "PositionQuality": float(f.position_quality),
                "SolutionType": float(f.solution_type)}

    def _vbox_time(self) -> dict[str, float]:
        f = self._fix()
        return {"TimeOfWeek": f.time_of_week_s, "GpsWeek": float(f.gps_week)}
