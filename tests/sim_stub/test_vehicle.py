"""The PX4 commander logic of one vehicle on an injected clock: failsafes, auto-disarm and refusals that take
seconds of real time over the wire are checked here in milliseconds."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_stub import PX4_HOME, custom_mode
from sim_stub.geo import local_frame
from sim_stub.telemetry import heartbeat
from sim_stub.vehicle import Report, Vehicle

M = mavlink


@pytest.fixture
def vehicle() -> tuple[Vehicle, list[M.MAVLink_message]]:
    sent: list[M.MAVLink_message] = []
    v = Vehicle(1, local_frame(np.zeros(3), PX4_HOME), sent.append, lambda sid, text: None)
    v.control(0.0)  # GPS lock: home set
    return v, sent


def at(v: Vehicle, altitude_m: float) -> None:
    v.observe(np.array([0.0, 0.0, -altitude_m]), np.zeros(3), 0.0, altitude_m <= 0.0, Report())


def command(v: Vehicle, sent: list, now_s: float, cmd: int, *params: float) -> int:
    v.handle(M.MAVLink_command_long_message(1, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params)))), now_s)
    acks = [m for m in sent if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    return acks[-1].result


def setpoint(v: Vehicle, now_s: float) -> None:
    v.handle(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7,
                                                             0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0), now_s)


def test_offboard_loss_with_land_selected_lands_and_heartbeat_reports_critical(vehicle):
    v, sent = vehicle
    v.set_param("COM_OBL_RC_ACT", 4)
    assert command(v, sent, 0.1, 400, 1) == M.MAV_RESULT_ACCEPTED
    at(v, 5.0)
    setpoint(v, 0.2)
    assert command(v, sent, 0.2, 176, 129, 6, 0) == M.MAV_RESULT_ACCEPTED
    v.control(1.1)
    assert v.mode == "OFFBOARD"  # 0.9 s since the last setpoint
    v.control(1.3)
    assert v.mode == "AUTO.LAND"
    assert "Failsafe: offboard lost, switching to Land" in sent[-1].text
    hb = heartbeat(v, 1.3)
    assert hb.custom_mode == custom_mode("AUTO.LAND") and hb.system_status == M.MAV_STATE_CRITICAL


def test_armed_on_the_ground_without_takeoff_disarms_after_com_disarm_prflt(vehicle):
    v, sent = vehicle
    assert command(v, sent, 1.0, 400, 1) == M.MAV_RESULT_ACCEPTED
    v.control(10.9)
    assert v.armed
    v.control(11.1)
    assert not v.armed and "auto preflight disarming" in sent[-1].text


def test_disarm_in_the_air_is_refused_unless_forced(vehicle):
    v, sent = vehicle
    command(v, sent, 0.1, 400, 1)
    at(v, 5.0)
    v.control(0.2)
    assert command(v, sent, 0.3, 400, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED and v.armed  # as PX4
    assert command(v, sent, 0.4, 400, 0, 21196) == M.MAV_RESULT_ACCEPTED and not v.armed
    assert not v.control(0.5).motors_on  # killed: the physics lets it fall


def test_mode_and_command_refusals_use_px4_results(vehicle):
    v, sent = vehicle
    assert command(v, sent, 0.1, 176, 1, 4, 4) == M.MAV_RESULT_DENIED  # AUTO.MISSION without a mission
    assert command(v, sent, 0.1, 176, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED  # OFFBOARD, no setpoints
    assert command(v, sent, 0.1, 42424) == M.MAV_RESULT_UNSUPPORTED
    assert v.mode == "AUTO.LOITER"


def test_takeoff_while_disarmed_waits_in_takeoff_mode_and_climbs_once_armed(vehicle):
    v, sent = vehicle
    at(v, 0.0)
    assert command(v, sent, 0.1, 22, *[float("nan")] * 7) == M.MAV_RESULT_ACCEPTED
    assert v.mode == "AUTO.TAKEOFF" and not v.control(0.2).motors_on
    assert command(v, sent, 0.3, 400, 1) == M.MAV_RESULT_ACCEPTED
    out = v.control(0.4)
    assert out.motors_on and out.vel_ned_mps[2] == pytest.approx(-1.5)  # MPC_TKO_SPEED, up


@pytest.mark.parametrize(("response", "gain"), [("fast", 1.0), ("px4", 0.95)])
def test_auto_modes_shape_their_setpoints_offboard_does_not_and_px4_vehicles_use_mpc_xy_p(response, gain):
    sent: list[M.MAVLink_message] = []
    v = Vehicle(1, local_frame(np.zeros(3), PX4_HOME), sent.append, lambda sid, text: None, response=response)
    v.control(0.0)
    assert command(v, sent, 0.1, 400, 1) == M.MAV_RESULT_ACCEPTED
    at(v, 5.0)
    assert command(v, sent, 0.1, 176, 1, 4, 3) == M.MAV_RESULT_ACCEPTED  # HOLD here
    v.observe(np.array([-1.0, 0.0, -5.0]), np.zeros(3), 0.0, False, Report())  # pushed 1 m south
    hold = v.control(0.2)
    assert hold.shaped and hold.vel_ned_mps[0] == pytest.approx(gain)  # MPC_XY_P for px4 vehicles
    setpoint(v, 0.3)
    assert command(v, sent, 0.3, 176, 129, 6, 0) == M.MAV_RESULT_ACCEPTED
    out = v.control(0.4)
    assert v.mode == "OFFBOARD" and not out.shaped and out.vel_ned_mps[0] == pytest.approx(1.0)


@pytest.mark.parametrize("speed_mps", [0.0, 0.5, 2.0])
def test_land_in_motion_lands_at_px4s_preprojected_stop_point(vehicle, speed_mps):
    """PX4's Land::on_activation moves the land point by the braking distance along the estimated velocity
    (Navigator::preproject_stop_point): v (v / (2 MPC_ACC_HOR) + 0.6 s) ahead, so no turning back."""
    v, sent = vehicle
    assert command(v, sent, 0.1, 400, 1) == M.MAV_RESULT_ACCEPTED
    v.observe(np.array([0.0, 0.0, -5.0]), np.array([0.0, speed_mps, 0.0]), 0.0, False, Report())  # flying east
    assert command(v, sent, 0.2, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    ahead_m = speed_mps * (speed_mps / (2 * 3.0) + 0.6)
    assert v.mode == "AUTO.LAND" and v.target_local_m[:2] == pytest.approx([0.0, ahead_m])
    out = v.control(0.3)
    assert out.vel_ned_mps[1] == pytest.approx(0.95 * ahead_m if v.response == "px4" else ahead_m)
    assert out.vel_ned_mps[2] == pytest.approx(0.7)  # MPC_LAND_SPEED
