"""What the refinement proof and the monitor take of a vehicle, whatever flies behind the port.

The proof (`bpverify.runtime.refinement`) needs two numbers of a vehicle besides its radius and the reference
profile's limits (`VehicleParams.plan_speed`, ``plan_accel``): how far it may be from its reference point
(``tracking_error``, in the gusts it is declared for) and how much of the estimation error reaches the truth
(``estimate_gain``). For the point mass both are computed (`tracking_error_bound`); for an airframe simulated
elsewhere (RotorPy) they are measured, and hold only within what was measured: `Envelope.facts` says whether
this flight is inside that, for the preflight.
"""

from __future__ import annotations

from dataclasses import dataclass

from bpverify.errors import InvalidArgument

from .pointmass import VehicleParams, estimate_gain, tracking_error_bound

__all__ = ["AIRFRAMES", "VEHICLE_MODELS", "Envelope", "envelope"]

VEHICLE_MODELS = ("point", "rotorpy")
AIRFRAMES = ("hummingbird", "crazyflie")


@dataclass(frozen=True)
class Envelope:
    """A vehicle's contract with the proof (SI units).

    ``tracking_error`` (m) bounds the true distance from the reference point with a perfect estimate, in gusts
    up to the vehicle's ``max_gust``; ``estimate_gain`` how much of an estimation error adds to it;
    ``max_speed``, ``max_accel`` the true vehicle's limits (the start row and `MissionResult` report them);
    ``facts`` (name, proved, sentence) the conditions under which those numbers hold, for the preflight;
    ``sample_dt`` the physics step (s), one `Samples` row each; ``continuous`` whether the bound holds for the
    continuous reference (`Vehicle.fly_through`) too, not only for rest-to-rest moves.
    """

    model: str
    tracking_error: float
    estimate_gain: float
    max_speed: float
    max_accel: float
    sample_dt: float
    facts: tuple[tuple[str, bool, str], ...] = ()
    source: str = ""
    continuous: bool = False


def envelope(model: str, vp: VehicleParams, airframe: str = "hummingbird", cell_size: float = 1.0,
             dims: int = 2) -> Envelope:
    """The `Envelope` of vehicle `model` (``point`` or ``rotorpy``) flown with `vp`'s reference profile in a
    `dims`-D world of `cell_size` m cells (a measured bound holds only for the moves that were measured)."""
    if model == "point":
        return Envelope("point", tracking_error_bound(vp), estimate_gain(vp), vp.max_speed, vp.max_accel,
                        vp.sim_dt, source=f"computed for the point mass in gusts up to {vp.max_gust:g} m/s",
                        continuous=True)
    if model == "rotorpy":
        from .rotorpy import rotorpy_envelope

        return rotorpy_envelope(vp, airframe, cell_size, dims)
    raise InvalidArgument(f"vehicle must be one of {', '.join(VEHICLE_MODELS)}, got vehicle={model!r}")
