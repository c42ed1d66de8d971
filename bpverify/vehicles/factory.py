"""Which vehicle a simulated mission flies: the point mass or RotorPy, by name (`MissionConfig.vehicle_model`)."""

from __future__ import annotations

from collections.abc import Sequence

from ..runtime.estimator import PoseEstimator
from ..runtime.sensors import WindGusts
from .envelope import envelope
from .pointmass import VehicleParams
from .port import VehiclePort

__all__ = ["make_vehicle", "vehicle_params"]


def make_vehicle(model: str, params: VehicleParams, position: Sequence[float], estimator: PoseEstimator,
                 wind: WindGusts | None = None, airframe: str = "hummingbird", cell_size: float = 1.0,
                 dims: int = 2) -> VehiclePort:
    """The simulated vehicle port `model` (``point``: `SimVehicle`; ``rotorpy``: `RotorPyVehicle` of `airframe`)
    on the ground at `position`, flown on `estimator`'s estimate in `wind`, in a `dims`-D world of `cell_size`
    m cells."""
    envelope(model, params, airframe, cell_size, dims)  # names a bad model or airframe
    if model == "rotorpy":
        from .rotorpy import RotorPyVehicle

        return RotorPyVehicle(params, airframe, position, estimator, wind, cell_size, dims)
    from .simulated import SimVehicle

    return SimVehicle(params, position, estimator, wind, axes=dims)


def vehicle_params(vehicle: str, airframe: str, dims: int) -> VehicleParams:
    """The default `VehicleParams` of a vehicle in a `dims`-D world: the point mass's defaults, or a RotorPy
    airframe's rating (a profile and a declared gust inside its measured sweep)."""
    if vehicle == "rotorpy":
        from .rotorpy import airframe as measured

        return VehicleParams(**measured(airframe).rated.get(dims, {}))
    return VehicleParams()
