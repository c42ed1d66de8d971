"""The simulated vehicle port: the point mass (the truth) in gusts, flown on its autopilot's position estimate.

The estimator's corrections move the estimate only, eased in at the vehicle's ``estimate_slew``; the truth
follows through the dynamics.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from ..runtime.estimator import PoseEstimator
from ..runtime.sensors import WindGusts
from .pointmass import Vehicle, VehicleParams, error_loop, tracking_error_bound
from .port import Phase, Samples

__all__ = ["SimVehicle"]

AIRBORNE = (Phase.TAKING_OFF, Phase.FLYING, Phase.LANDING)


@functools.lru_cache(maxsize=16)
def _bound(params: VehicleParams) -> float:
    return tracking_error_bound(params)


class SimVehicle:
    """The simulated vehicle port: `Vehicle` (the truth) in gusts, flown on its `PoseEstimator`'s estimate.

    The estimator's error reaches the autopilot eased in at ``params.estimate_slew``: a correction moves the
    estimate at most that fast, never the vehicle. The tracking monitor watches what an autopilot can see:
    the estimate's offset from the reference, less the loop's known response to the estimate's own
    corrections (`error_loop`), must stay within `tracking_error_bound` — what is left is the wind's and the
    sampling's part, the one the bound covers.

    Parameters
    ----------
    params : VehicleParams
    position : array_like
        Start position on the ground (m).
    estimator : PoseEstimator
    wind : WindGusts, optional
    axes : int
        How many axes a move may change at once (the world's dimensions): `Vehicle`'s ``axes``.
    """

    def __init__(self, params: VehicleParams, position: Sequence[float], estimator: PoseEstimator,
                 wind: WindGusts | None = None, axes: int = 3):
        self.params = params
        self.vehicle = Vehicle(params, position, axes=axes)
        self.estimator = estimator
        self.wind = wind
        self.bound = _bound(params)
        self._pending: tuple[np.ndarray, np.ndarray | None] | None = None
        self._offset = estimator.error.copy()  # the estimation error the autopilot flies on
        self._loop = error_loop(params.bandwidth, params.sim_dt)
        self._response = np.zeros((2, 3))  # the loop's response to the estimation error, per axis
        self._next_fix = 0.0
        self._tracking_alarm = False

    @property
    def time(self) -> float:
        return self.vehicle.time

    @property
    def phase(self) -> Phase:
        return self.vehicle.phase

    @property
    def busy(self) -> bool:
        return self.vehicle.busy

    @property
    def odometry(self) -> float:
        return self.vehicle.odometry

    def truth(self) -> np.ndarray:
        return self.vehicle.position

    def estimate(self) -> np.ndarray:
        return self.vehicle.position + self._offset

    def takeoff(self) -> None:
        self.vehicle.takeoff()

    def land(self) -> None:
        self.vehicle.land(margin=self.estimator.allowance)

    @property
    def move_end(self) -> float:
        return self.vehicle.move_end

    @property
    def rest_time(self) -> float:
        return self.vehicle.rest_time

    def reference_state(self, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The vehicle's reference at `t` (`Vehicle.reference_state`; a reference not yet taken is not in it)."""
        return self.vehicle.reference_state(t)

    def halt(self) -> np.ndarray:
        """Brake to a hover (`Vehicle.halt`), forgetting a reference not yet taken; where the reference rests."""
        self._pending = None
        return self.vehicle.halt()

    def goto(self, reference: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Track `reference` (m) from the next step on: rest to rest, or with `velocity` (m/s) a move that
        reaches it at that velocity one control period later (`Vehicle.fly_through`)."""
        self._pending = (np.asarray(reference, dtype=np.float64),
                         None if velocity is None else np.asarray(velocity, dtype=np.float64))

    def advance(self, n: int) -> Samples:
        """Integrate `n` steps of ``sim_dt``."""
        v, est, dt = self.vehicle, self.estimator, self.params.sim_dt
        slew = self.params.estimate_slew * dt
        ts = np.empty(n)
        truth = np.empty((n, 3))
        estimate = np.empty((n, 3))
        velocity = np.empty((n, 3))
        acceleration = np.empty((n, 3))
        airborne = np.empty(n, dtype=bool)
        alarms: list[tuple[float, str, str]] = []
        notices: list[tuple[float, str, str]] = []
        offset, response = self._offset, self._response
        step, b = self._loop
        for j in range(n):
            gap = est.error - offset
            norm = math.sqrt(float(gap @ gap))
            if norm > 0:
                offset = offset + (gap if norm <= slew else gap * (slew / norm))
            wind = None if self.wind is None else self.wind.step(dt)
            integrated = v.phase in AIRBORNE
            reference = None
            if self._pending is not None and v.phase == Phase.FLYING:  # keep one sent during the climb
                reference, through = self._pending
                self._pending = None
                if through is not None:
                    v.fly_through(reference, through)
                    reference = None
            x = v.step(dt, reference, wind, offset)
            response = step @ response + b[:, None] * offset if integrated else np.zeros((2, 3))
            t = v.time
            phase = v.phase
            seen = x + offset
            if phase in (Phase.TAKING_OFF, Phase.FLYING):
                miss = seen - v.reference - response[0] - offset
                err = math.sqrt(float(miss @ miss))
                if err > self.bound + 1e-9 and not self._tracking_alarm:
                    self._tracking_alarm = True
                    alarms.append((t, "tracking", f"tracking error {err:.4f} m (the estimate's offset from the "
                                                  f"reference less the response to its corrections) exceeds the "
                                                  f"proved bound {self.bound:.4f} m (wind beyond the vehicle's "
                                                  f"max_gust {self.params.max_gust:g} m/s?)"))
            if t >= self._next_fix - 1e-9:
                self._next_fix += est.interval
                report = est.update(t, x, phase in AIRBORNE)
                if report is not None:
                    (alarms if report[1] else notices).append((t, "gps", report[0]))
            ts[j], truth[j], estimate[j], airborne[j] = t, x, seen, phase in AIRBORNE
            velocity[j], acceleration[j] = v.velocity, v.acceleration
        self._offset, self._response = offset, response
        return Samples(ts, truth, estimate, airborne, velocity, acceleration, alarms, notices)
