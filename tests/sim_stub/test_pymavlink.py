"""pymavlink's own client (mavutil) talks to the emulator as to PX4."""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")  # PX4 speaks MAVLink 2
from pymavlink import mavutil

from sim_stub import Swarm


@pytest.fixture
def link(make_swarm) -> Iterator[tuple[Swarm, mavutil.mavfile]]:
    swarm = make_swarm(2, response="fast")  # reported positions checked against the truth: no estimate errors
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{swarm.gcs_ports[1]}", source_system=246, dialect="common")
    try:
        conn.wait_heartbeat(timeout=5)
        yield swarm, conn
    finally:
        conn.close()


def recv(conn: mavutil.mavfile, kind: str, **match: object):
    """Next message of a type whose fields match (AssertionError after 5 s)."""
    for _ in range(500):
        msg = conn.recv_match(type=kind, blocking=True, timeout=5)
        assert msg is not None, f"no {kind}"
        if all(getattr(msg, k) == v for k, v in match.items()):
            return msg
    raise AssertionError(f"no {kind} with {match}")


def test_heartbeat_decodes_as_px4_quadrotor_in_loiter(link):
    _, conn = link
    hb = recv(conn, "HEARTBEAT")
    assert hb.get_srcSystem() == 2 and hb.get_srcComponent() == 1
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arm_and_mode_switches_show_in_heartbeat_and_acks_target_the_sender(link):
    swarm, conn = link
    conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 246
    conn.set_mode("POSCTL")
    recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    hb = recv(conn, "HEARTBEAT", custom_mode=3 << 16)
    assert mavutil.mode_string_v10(hb) == "POSCTL" and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert swarm.vehicle(2).armed and not swarm.vehicle(1).armed
    conn.set_mode("OFFBOARD")  # no setpoints streaming
    first = recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    second = recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    assert first.result == mavutil.mavlink.MAV_RESULT_ACCEPTED  # always, like PX4: the real result comes second
    assert second.result == mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    conn.mav.command_long_send(2, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0)  # unknown command
    assert recv(conn, "COMMAND_ACK", command=31000).result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED


def test_int_parameters_are_bytewise_and_param_set_is_echoed(link):
    swarm, conn = link
    conn.mav.param_request_read_send(2, 1, b"COM_OBL_RC_ACT", -1)
    value = recv(conn, "PARAM_VALUE", param_id="COM_OBL_RC_ACT")
    assert value.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 5
    conn.mav.param_set_send(2, 1, b"MIS_TAKEOFF_ALT", 7.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(conn, "PARAM_VALUE", param_id="MIS_TAKEOFF_ALT").param_value == pytest.approx(7.5)
    four = struct.unpack("<f", struct.pack("<i", 4))[0]
    conn.mav.param_set_send(2, 1, b"COM_OBL_RC_ACT", four, mavutil.mavlink.MAV_PARAM_TYPE_INT32)
    echoed = recv(conn, "PARAM_VALUE", param_id="COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", echoed.param_value))[0] == 4
    assert any("COM_OBL_RC_ACT = 4" in text for _, sid, text in swarm.events() if sid == 2)


def test_message_interval_changes_the_stream_rate(link):
    _, conn = link
    conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                               mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1, 0, 0, 0, 0, 0)
    recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)  # one may be in flight
    assert conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1.0) is None
    conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                               mavutil.mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    home = recv(conn, "HOME_POSITION")
    assert home.latitude == pytest.approx(473977420, abs=2) and home.altitude == pytest.approx(488000, abs=5)


def test_position_setpoints_fly_to_the_local_ned_point(link):
    swarm, conn = link
    swarm.set_param(2, "MPC_TKO_SPEED", 3.0)
    position_mask = 0b110111111000  # use x, y, z only (MAVSDK's set_position_ned uses yaw too)

    def setpoint() -> None:
        conn.mav.set_position_target_local_ned_send(0, 2, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, position_mask,
                                                    4.0, -3.0, -6.0, 0, 0, 0, 0, 0, 0, 0, 0)

    setpoint()
    conn.set_mode("OFFBOARD")
    assert recv(conn, "COMMAND_ACK", command=mavutil.mavlink.MAV_CMD_DO_SET_MODE).result == 0
    conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    for _ in range(150):  # 10 Hz for up to 15 s
        setpoint()
        truth = swarm.vehicle(2)
        if truth.pos_ned_m == pytest.approx((4.0, 0.0, -6.0), abs=0.2):
            break
        time.sleep(0.1)
    assert truth.mode == "OFFBOARD" and truth.armed
    assert truth.pos_ned_m == pytest.approx((4.0, 0.0, -6.0), abs=0.2)  # local (4, -3, -6) from a home 3 m east
    while conn.recv_match(blocking=False) is not None:  # drop what queued up during the flight
        pass
    local = recv(conn, "LOCAL_POSITION_NED")
    assert (local.x, local.y, local.z) == pytest.approx((4.0, -3.0, -6.0), abs=0.3)
