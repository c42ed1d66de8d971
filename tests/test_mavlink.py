"""MAVLink: a mission flown against the MAVLink vehicle server over 127.0.0.1 UDP lands at its goal."""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from bpverify.runtime.mission import MissionConfig, load_mission, vehicle_for  # noqa: E402
from bpverify.runtime.world import NavWorld  # noqa: E402
from bpverify.vehicles import Phase  # noqa: E402
from bpverify.vehicles.mavlink import (  # noqa: E402
    MavlinkError,
    MavlinkVehicle,
    VehicleServer,
    fly_mavlink,
    ned_to_world,
    world_to_ned,
)
from bpverify.vehicles.pointmass import VehicleParams  # noqa: E402

WORLD = '''"""One patrol, for the MAVLink test."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

STRATEGY = "priority"
WORLD = """
world small
map
########
#S.....#
#......#
#..#...#
#.....G#
########
patrol 1,2 6,2
"""


def model():
    return navigation_program(parse_world(WORLD, "small"), NavOptions(), name="nav-small")
'''


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    path = tmp_path_factory.mktemp("mavlink") / "small_nav.py"
    path.write_text(WORLD)
    return load_mission(path, {})


def start_of(mission, params):
    return NavWorld(mission.plan, params.takeoff_height).ground(mission.plan.flight_start)


def test_frames_round_trip():
    origin = (1.5, 1.5, 0.0)
    ned = world_to_ned((2.5, 4.5, 1.5), origin)
    assert ned == (3.0, 1.0, -1.5)
    assert np.allclose(ned_to_world(ned, origin), (2.5, 4.5, 1.5))


def test_a_mission_over_mavlink_lands_at_the_goal(mission, tmp_path):
    config = MissionConfig()
    params = vehicle_for(mission.plan, config.vehicle)
    with VehicleServer(params, start_of(mission, params), time_scale=20.0) as server:
        result = fly_mavlink(mission, server.url, config, record=tmp_path / "mavlink.jsonl")
        assert server.vehicle.phase == Phase.LANDED and not server.armed
        goal = NavWorld(mission.plan, params.takeoff_height).centre(mission.plan.flight_goal)
        assert np.linalg.norm(server.vehicle.position[:2] - goal[:2]) < 0.1
    assert result.outcome == "reached_goal", result.reason
    assert result.collision is None and result.alarms == [] and result.min_clearance > 0.1
    assert result.odometry > 5 and len(result.trajectory) > 100


def test_refusals_and_silence_are_errors(mission):
    params = vehicle_for(mission.plan, VehicleParams())
    with VehicleServer(params, start_of(mission, params), time_scale=20.0) as server:
        client = MavlinkVehicle(server.url, replace(params, takeoff_height=3.0), start_of(mission, params))
        with pytest.raises(MavlinkError, match="refused command 22"):  # MAV_CMD_NAV_TAKEOFF to another height
            client.takeoff()
        with pytest.raises(MavlinkError, match="refused command 21"):  # MAV_CMD_NAV_LAND on the ground
            client.land()
        client.close()
        port = server.port
    with pytest.raises(MavlinkError, match="no heartbeat"):
        MavlinkVehicle(f"udpout:127.0.0.1:{port}", params, (0, 0, 0), timeout=0.5)


def test_a_lost_acknowledgement_is_sent_again_and_done_once(mission, monkeypatch):
    """UDP may drop the ack (a busy reader's full buffer): the client sends the command again, and the
    vehicle answers the retransmission without doing it twice (a second take-off would be refused)."""
    params = vehicle_for(mission.plan, VehicleParams())
    with VehicleServer(params, start_of(mission, params), time_scale=20.0) as server:
        send, dropped, done = server.conn.mav.command_ack_send, [], []
        handle = server._handle

        def lossy(command, result):
            if command not in dropped:  # the first ack of every command is lost
                dropped.append(command)
                return None
            return send(command, result)

        def counting(msg):
            if msg.get_type() == "COMMAND_LONG":
                done.append((msg.command, msg.confirmation))
            handle(msg)

        monkeypatch.setattr(server.conn.mav, "command_ack_send", lossy)
        monkeypatch.setattr(server, "_handle", counting)
        client = MavlinkVehicle(server.url, params, start_of(mission, params))
        client.takeoff()
        assert server.armed and server.vehicle.phase in (Phase.TAKING_OFF, Phase.FLYING)
        assert sorted(dropped) == [22, 400]  # take-off and arm: each lost once, each retransmitted
        assert all(any(c == cmd and k > 0 for c, k in done) for cmd in (22, 400))
        client.close()


def test_a_vehicle_that_streams_but_never_acknowledges_is_an_error(mission, monkeypatch):
    """Positions keep coming, the acknowledgement never does: an error after the timeout, not a wait for ever."""
    params = vehicle_for(mission.plan, VehicleParams())
    with VehicleServer(params, start_of(mission, params), time_scale=20.0) as server:
        monkeypatch.setattr(server.conn.mav, "command_ack_send", lambda *a: None)
        client = MavlinkVehicle(server.url, params, start_of(mission, params), timeout=1.5)
        with pytest.raises(MavlinkError, match="no acknowledgement of command 400 within 1.5 s"):
            client.takeoff()
        client.close()


def test_a_long_wait_for_telemetry_is_no_error_while_positions_come(mission):
    """Waiting out a long period (here 1 s of wall time, more than the 0.3 s timeout) is fine while the
    vehicle keeps reporting its position: only silence is an error there."""
    params = vehicle_for(mission.plan, VehicleParams())
    with VehicleServer(params, start_of(mission, params), time_scale=20.0) as server:
        client = MavlinkVehicle(server.url, params, start_of(mission, params), timeout=0.3)
        samples = client.advance(round(20.0 / params.sim_dt))  # 20 s of the vehicle's time, 1 s of ours
        assert client.time >= 20.0 - 1e-9 and len(samples.t) > 10
        client.close()
