"""The vehicle interface: what a mission commands and reads of a vehicle, whatever flies behind it."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np

__all__ = ["Phase", "Samples", "VehiclePort"]


class Phase(StrEnum):
    """Flight phase; the order is grounded -> taking_off -> flying -> landing -> landed."""

    GROUNDED = "grounded"
    TAKING_OFF = "taking_off"
    FLYING = "flying"
    LANDING = "landing"
    LANDED = "landed"


@dataclass
class Samples:
    """What one stretch of flight produced, one row per integration step."""

    t: np.ndarray  # (n,) s
    truth: np.ndarray  # (n, 3) true position, m
    estimate: np.ndarray  # (n, 3) the autopilot's estimate, m
    airborne: np.ndarray  # (n,) bool
    velocity: np.ndarray  # (n, 3) true velocity, m/s
    acceleration: np.ndarray  # (n, 3) true acceleration over the step, m/s²
    alarms: list[tuple[float, str, str]]  # (time, kind, message) of broken assumptions
    notices: list[tuple[float, str, str]] = field(default_factory=list)  # (time, kind, message) of faults handled


class VehiclePort(Protocol):
    """What a mission commands and reads of a vehicle (`SimVehicle`, or a real one over MAVLink).

    `time` is the mission clock (s, 0 at the start); `advance(n)` lets ``n`` integration steps of the
    mission's ``sim_dt`` pass and returns what the vehicle did meanwhile. `goto` with a `velocity` asks for a
    move that reaches the reference at that velocity one control period later, then brakes unless another
    such move continues it (the point mass's `Vehicle.fly_through`); a port that flies rest to rest only
    refuses it (`InvalidArgument`).
    """

    @property
    def time(self) -> float: ...
    @property
    def phase(self) -> Phase: ...
    @property
    def busy(self) -> bool: ...
    @property
    def odometry(self) -> float: ...
    def truth(self) -> np.ndarray: ...
    def estimate(self) -> np.ndarray: ...
    def takeoff(self) -> None: ...
    def land(self) -> None: ...
    def halt(self) -> np.ndarray: ...
    def goto(self, reference: np.ndarray, velocity: np.ndarray | None = None) -> None: ...
    def advance(self, n: int) -> Samples: ...
