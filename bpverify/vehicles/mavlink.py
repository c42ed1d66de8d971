"""Flying over MAVLink (pymavlink, the optional extra ``mavlink``): a vehicle port, and a vehicle to fly against.

`MavlinkVehicle` commands a vehicle the way ground stations and companion computers command PX4 or
ArduPilot: arm and take off with ``COMMAND_LONG``, position set-points with
``SET_POSITION_TARGET_LOCAL_NED``, land with ``MAV_CMD_NAV_LAND``; it reads the pose from
``LOCAL_POSITION_NED`` and the flight phase from ``EXTENDED_SYS_STATE``. It is a `VehiclePort`, so `fly`
flies a mission with it (`fly_mavlink`).

`VehicleServer` is a small MAVLink vehicle: the project's own `Vehicle`, on 127.0.0.1 UDP, on a clock that
runs `time_scale` times faster than the wall clock, so tests fly real MAVLink traffic in a few seconds.

Frames: the world is x, y (cells' axes) and z up, in metres; the local NED frame has its origin at the
vehicle's start on the ground, north along world y, east along world x and down along -z (a proper
rotation).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from bpverify.errors import BPError, InvalidArgument

from ..runtime.mission import Mission, MissionConfig, MissionResult, fly, vehicle_for
from ..runtime.world import NavWorld
from .pointmass import Vehicle, VehicleParams
from .port import Phase, Samples

__all__ = ["MavlinkError", "MavlinkVehicle", "VehicleServer", "fly_mavlink", "ned_to_world", "world_to_ned"]


class MavlinkError(BPError):
    """pymavlink is missing, or the vehicle does not answer or refuses a command."""


def _mavutil():
    try:
        from pymavlink import mavutil
    except ImportError:
        raise MavlinkError("MAVLink needs pymavlink: pip install -e '.[mavlink]'") from None
    return mavutil


def world_to_ned(p: Sequence[float], origin: Sequence[float]) -> tuple[float, float, float]:
    """World (x, y, z up) to local NED about `origin`."""
    d = np.asarray(p, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    return float(d[1]), float(d[0]), float(-d[2])


def ned_to_world(ned: Sequence[float], origin: Sequence[float]) -> np.ndarray:
    """Local NED about `origin` to world (x, y, z up)."""
    n, e, d = ned
    return np.asarray(origin, dtype=np.float64) + np.array([e, n, -d], dtype=np.float64)


_POSITION_ONLY = 0b0000_1101_1111_1000  # ignore velocity, acceleration, yaw and yaw rate
_RESEND = 0.5  # s without an acknowledgement before a command is sent again


class VehicleServer:
    """A MAVLink vehicle on ``127.0.0.1:port`` (UDP): a simulated `Vehicle` on a fast clock, in a thread.

    Parameters
    ----------
    params : VehicleParams
    position : sequence of 3 floats
        Start position on the ground, in world coordinates (m); the origin of its local NED frame.
    port : int
        UDP port to listen on (0: a free one, see `port`).
    time_scale : float
        Simulated seconds per wall-clock second.
    rate : float
        ``LOCAL_POSITION_NED`` messages per simulated second.

    Use as a context manager, or `start` and `stop`.
    """

    def __init__(self, params: VehicleParams, position: Sequence[float], port: int = 0, time_scale: float = 1.0,
                 rate: float = 20.0):
        mavutil = _mavutil()
        if not time_scale > 0 or not rate > 0:
            raise InvalidArgument(f"time_scale and rate must be > 0, got time_scale={time_scale!r}, rate={rate!r}")
        self.params, self.origin = params, np.asarray(position, dtype=np.float64)
        self.vehicle = Vehicle(params, self.origin)
        self.time_scale, self.interval = float(time_scale), 1.0 / rate
        if port == 0:
            import socket

            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
        self.port = port
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.mavlink = mavutil.mavlink
        self.armed = False
        self.reference: np.ndarray | None = None
        self._last_command: tuple | None = None  # ((command, param1, param7), result) of the last one done
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"mavlink-vehicle-{port}", daemon=True)

    @property
    def url(self) -> str:
        """The address a client connects to."""
        return f"udpout:127.0.0.1:{self.port}"

    def start(self) -> VehicleServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()

    def __enter__(self) -> VehicleServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve(self) -> None:
        m, v, dt = self.mavlink, self.vehicle, self.params.sim_dt
        wall0 = time.monotonic()
        next_pose = next_beat = 0.0
        while not self._stop.is_set():
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                self._handle(msg)
            due = (time.monotonic() - wall0) * self.time_scale
            while v.time + dt <= due:
                v.step(dt, self.reference)
                if v.phase == Phase.LANDED:
                    self.armed = False
                if v.time >= next_pose:
                    next_pose += self.interval
                    p, vel = world_to_ned(v.position, self.origin), world_to_ned(v.velocity, (0, 0, 0))
                    self.conn.mav.local_position_ned_send(int(round(v.time * 1000)), *p, *vel)
                    self.conn.mav.extended_sys_state_send(m.MAV_VTOL_STATE_UNDEFINED, self._landed_state())
                if v.time >= next_beat:
                    next_beat += 1.0
                    mode = m.MAV_MODE_FLAG_GUIDED_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.conn.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, mode, 0,
                                                 m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY)
            time.sleep(0.0005)

    def _landed_state(self) -> int:
        m, phase = self.mavlink, self.vehicle.phase
        return {Phase.TAKING_OFF: m.MAV_LANDED_STATE_TAKEOFF, Phase.FLYING: m.MAV_LANDED_STATE_IN_AIR,
                Phase.LANDING: m.MAV_LANDED_STATE_LANDING}.get(phase, m.MAV_LANDED_STATE_ON_GROUND)

    def _handle(self, msg) -> None:
        m, v = self.mavlink, self.vehicle
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.coordinate_frame == m.MAV_FRAME_LOCAL_NED:
            self.reference = ned_to_world((msg.x, msg.y, msg.z), self.origin)
        elif kind == "COMMAND_LONG":
            key = (msg.command, msg.param1, msg.param7)
            if msg.confirmation > 0 and self._last_command is not None and self._last_command[0] == key:
                self.conn.mav.command_ack_send(msg.command, self._last_command[1])  # a retransmission: the
                return                                                             # same answer, done once
            ok = False
            if msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
                ok = v.phase in (Phase.GROUNDED, Phase.LANDED)
                self.armed = ok and msg.param1 == 1
            elif msg.command == m.MAV_CMD_NAV_TAKEOFF:
                ok = self.armed and v.phase in (Phase.GROUNDED, Phase.LANDED) and \
                    abs(msg.param7 - self.params.takeoff_height) < 0.01
                if ok:
                    v.takeoff()
                    self.reference = None
            elif msg.command == m.MAV_CMD_NAV_LAND:
                ok = v.phase == Phase.FLYING
                if ok:
                    v.land()
            elif msg.command == m.MAV_CMD_DO_PAUSE_CONTINUE and msg.param1 == 0:  # hold: brake where it is
                ok = v.phase in (Phase.TAKING_OFF, Phase.FLYING)
                if ok:
                    v.halt()
                    self.reference = None
            result = m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
            self._last_command = (key, result)
            self.conn.mav.command_ack_send(msg.command, result)


class MavlinkVehicle:
    """A `VehiclePort` over MAVLink: commands and telemetry of a vehicle at `url`.

    Parameters
    ----------
    url : str
        A pymavlink connection string, e.g. ``udpout:127.0.0.1:14550``.
    params : VehicleParams
        The vehicle's parameters as the mission knows them (take-off height, ``sim_dt`` of `advance`,
        the tracking error bound that `busy` allows).
    origin : sequence of 3 floats
        Where its local NED frame's origin is in world coordinates (its start on the ground).
    timeout : float
        Wall-clock seconds to wait for telemetry or an acknowledgement.
    """

    def __init__(self, url: str, params: VehicleParams, origin: Sequence[float], timeout: float = 5.0):
        mavutil = _mavutil()
        self.mavlink = mavutil.mavlink
        self.params, self.origin, self.timeout = params, np.asarray(origin, dtype=np.float64), float(timeout)
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.conn.mav.heartbeat_send(self.mavlink.MAV_TYPE_GCS, self.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.conn.wait_heartbeat(timeout=self.timeout) is None:
            raise MavlinkError(f"no heartbeat from {url} within {self.timeout:g} s")
        self._landed_state = self.mavlink.MAV_LANDED_STATE_ON_GROUND
        self._flown = False
        self._position = self.origin.copy()
        self._speed = 0.0
        self._odometry = 0.0
        self._target: np.ndarray | None = None
        self._t0: float | None = None
        self._vehicle_time = 0.0
        self._acks: dict[int, int] = {}
        self._poll_until(lambda: self._t0 is not None, "telemetry (LOCAL_POSITION_NED)")
        self._clock = 0.0

    # -- reading -------------------------------------------------------------------------------------------
    def _take(self, msg) -> tuple[float, np.ndarray] | None:
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            self._acks[msg.command] = msg.result
        elif kind == "EXTENDED_SYS_STATE":
            self._landed_state = msg.landed_state
            if msg.landed_state != self.mavlink.MAV_LANDED_STATE_ON_GROUND:
                self._flown = True
        elif kind == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms / 1000.0
            if self._t0 is None:
                self._t0 = t
            p = ned_to_world((msg.x, msg.y, msg.z), self.origin)
            self._odometry += float(np.linalg.norm(p - self._position))
            self._position, self._speed = p, math.sqrt(msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2)
            self._vehicle_time = t - self._t0
            return self._vehicle_time, p, ned_to_world((msg.vx, msg.vy, msg.vz), np.zeros(3))
        return None

    def _poll_until(self, done, what: str, resend=None) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """Read messages until `done()`. Waiting for an acknowledgement (`resend`, called every `_RESEND` s: a
        command whose acknowledgement, or itself, UDP lost), `MavlinkError` comes `timeout` s after the start,
        whatever else arrives; waiting for telemetry, after `timeout` s without a position."""
        out = []
        now = time.monotonic()
        deadline, again = now + self.timeout, now + _RESEND
        while not done():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            now = time.monotonic()
            if msg is not None:
                sample = self._take(msg)
                if sample is not None:
                    out.append(sample)
                    if resend is None:
                        deadline = now + self.timeout
            if now > deadline:
                raise MavlinkError(f"the vehicle sent no {what} within {self.timeout:g} s")
            if resend is not None and now > again:
                resend()
                again = now + _RESEND
        return out

    @property
    def time(self) -> float:
        return self._clock

    @property
    def phase(self) -> Phase:
        m, s = self.mavlink, self._landed_state
        if s == m.MAV_LANDED_STATE_TAKEOFF:
            return Phase.TAKING_OFF
        if s == m.MAV_LANDED_STATE_IN_AIR:
            return Phase.FLYING
        if s == m.MAV_LANDED_STATE_LANDING:
            return Phase.LANDING
        return Phase.LANDED if self._flown else Phase.GROUNDED

    @property
    def busy(self) -> bool:
        """Still moving, or farther from the last set-point than a few centimetres."""
        if self._target is None:
            return False
        return self._speed > 0.05 or float(np.linalg.norm(self._position - self._target)) > 0.1

    @property
    def odometry(self) -> float:
        return self._odometry

    def truth(self) -> np.ndarray:
        """The reported position (m): what the vehicle knows of itself."""
        return self._position.copy()

    def estimate(self) -> np.ndarray:
        return self._position.copy()

    # -- commanding ------------------------------------------------------------------------------------------
    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.pop(command, None)
        sent = [0]

        def send() -> None:  # MAVLink's retransmission: the same command, its confirmation counted up
            self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component, command,
                                            min(sent[0], 255), *p)
            sent[0] += 1

        send()
        self._poll_until(lambda: command in self._acks, f"acknowledgement of command {command}", send)
        if self._acks[command] != self.mavlink.MAV_RESULT_ACCEPTED:
            raise MavlinkError(f"the vehicle refused command {command} (result {self._acks[command]})")

    def takeoff(self) -> None:
        """Arm, then take off to the take-off height."""
        m = self.mavlink
        self._command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self._command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, self.params.takeoff_height)
        self._t0 += self._vehicle_time - self._clock  # the mission clock and the vehicle's agree from here on
        self._vehicle_time = self._clock
        self._flown = True
        self._target = self.origin + np.array([0.0, 0.0, self.params.takeoff_height])

    def land(self) -> None:
        self._command(self.mavlink.MAV_CMD_NAV_LAND)
        self._target = None

    def halt(self) -> np.ndarray:
        """Hold: the vehicle brakes and hovers where it is (``MAV_CMD_DO_PAUSE_CONTINUE``, pause), a climb too.
        Returns where it was when it acknowledged (it stops within its braking distance of there)."""
        self._command(self.mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0)
        self._target = None
        return self._position.copy()

    def goto(self, reference: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Send a position set-point (world coordinates, m); the autopilot flies to it and stops, so a
        `velocity` is refused (`fly_mavlink` flies rest to rest)."""
        if velocity is not None:
            raise InvalidArgument("a MAVLink vehicle flies to position set-points and stops: fly it rest to rest")
        self._target = np.asarray(reference, dtype=np.float64)
        n, e, d = world_to_ned(self._target, self.origin)
        self.conn.mav.set_position_target_local_ned_send(
            int(round(self._vehicle_time * 1000)), self.conn.target_system, self.conn.target_component,
            self.mavlink.MAV_FRAME_LOCAL_NED, _POSITION_ONLY, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def advance(self, n: int) -> Samples:
        """Wait until the vehicle's clock has moved on by ``n`` steps of ``sim_dt``; its telemetry meanwhile."""
        self._clock += n * self.params.sim_dt
        end = self._clock
        samples = self._poll_until(lambda: self._vehicle_time >= end - 1e-9, "telemetry (LOCAL_POSITION_NED)")
        if not samples:
            samples = [(self._vehicle_time, self._position.copy(), np.zeros(3))]
        ts = np.array([s[0] for s in samples])
        pos = np.array([s[1] for s in samples])
        vel = np.array([s[2] for s in samples])
        acc = np.gradient(vel, ts, axis=0) if len(ts) > 1 and np.all(np.diff(ts) > 0) else np.zeros_like(vel)
        airborne = np.full(len(ts), self.phase in (Phase.TAKING_OFF, Phase.FLYING, Phase.LANDING))
        # a real vehicle reports its own estimate: it stands for the truth too
        return Samples(ts, pos, pos.copy(), airborne, vel, acc, [])

    def close(self) -> None:
        self.conn.close()


def fly_mavlink(mission: Mission, url: str, config: MissionConfig | None = None,
                record: str | os.PathLike | None = None, timeout: float = 5.0) -> MissionResult:
    """Fly `mission` with the vehicle at `url` (its local NED origin at the mission's start cell, on the ground),
    rest to rest: the autopilot stops at each position set-point."""
    config = replace(config or MissionConfig(), reference="rest-to-rest")
    params = vehicle_for(mission.plan, config.vehicle)
    world = NavWorld(mission.plan, params.takeoff_height)
    vehicle = MavlinkVehicle(url, params, world.ground(mission.plan.flight_start), timeout)
    try:
        return fly(mission, config, record, vehicle=vehicle)
    finally:
        vehicle.close()
