"""The vehicles a mission flies, behind one interface (`VehiclePort`).

- `pointmass`: the project's simulated multirotor, a 3D point mass with speed and acceleration limits;
- `simulated`: that point mass in gusts, flown on its autopilot's position estimate (`SimVehicle`);
- `mavlink`: a vehicle over MAVLink (PX4, ArduPilot), and a small MAVLink vehicle to test against.
"""

from .port import Phase, Samples, VehiclePort

__all__ = ["Phase", "Samples", "VehiclePort"]
