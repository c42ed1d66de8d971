"""The vehicles a mission flies, behind one interface (`VehiclePort`).

- `pointmass`: the project's simulated multirotor, a 3D point mass with speed and acceleration limits;
- `simulated`: that point mass in gusts, flown on its autopilot's position estimate (`SimVehicle`);
- `rotorpy`: RotorPy's rigid-body quadrotor and SE(3) controller (`RotorPyVehicle`, the ``rotorpy`` extra);
- `mavlink`: a vehicle over MAVLink (PX4, ArduPilot), and a small MAVLink vehicle to test against;
- `envelope`: what the refinement proof takes of each (its tracking bound, computed or measured);
- `factory`: the simulated vehicle a mission flies, by name (`MissionConfig.vehicle_model`).
"""

from .port import Phase, Samples, VehiclePort

__all__ = ["Phase", "Samples", "VehiclePort"]
