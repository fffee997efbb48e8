"""Runtime faults, seen by a pymavlink ground station and in the emulator's truth and log."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from sim_stub import Swarm

M = mavutil.mavlink
FAST = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 1.0, "MIS_TAKEOFF_ALT": 5.0,
        "RTL_RETURN_ALT": 8.0}


@pytest.fixture
def gcs(make_swarm) -> Iterator[tuple[Swarm, list[mavutil.mavfile]]]:
    swarm = make_swarm(2, params=FAST, response="fast")  # tight truth checks: no estimate errors, whatever the default
    conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=246, dialect="common")
             for port in swarm.gcs_ports]
    try:
        for conn in conns:
            conn.wait_heartbeat(timeout=5)
        yield swarm, conns
    finally:
        for conn in conns:
            conn.close()


def heartbeat_within(conn: mavutil.mavfile, seconds: float) -> bool:
    return conn.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds) is not None


def drain(conn: mavutil.mavfile) -> None:
    while conn.recv_match(blocking=False) is not None:
        pass


def command(conn: mavutil.mavfile, sysid: int, cmd: int, *params: float, texts: list[str] | None = None) -> int:
    """Send COMMAND_LONG and return the ACK's result (STATUSTEXTs seen on the way go to texts)."""
    conn.mav.command_long_send(sysid, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params))))
    for _ in range(1000):
        msg = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=5)
        assert msg is not None, f"no ACK for {cmd}"
        if msg.get_type() == "STATUSTEXT" and texts is not None:
            texts.append(msg.text)
        elif msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
            return msg.result
    raise AssertionError(f"no ACK for {cmd}")


def test_link_down_silences_only_that_vehicle_until_link_up(gcs):
    swarm, (one, two) = gcs
    swarm.inject(1, "link_down")
    time.sleep(0.2)
    drain(one)
    assert not heartbeat_within(one, 1.5)
    assert heartbeat_within(two, 1.5)
    assert "link_down" in swarm.vehicle(1).faults and swarm.vehicle(2).faults == ()
    swarm.inject(1, "link_up")
    assert heartbeat_within(one, 2.0)


def test_downlink_loss_still_executes_commands_but_nothing_comes_back(gcs):
    swarm, (one, _) = gcs
    swarm.inject(1, "packet_loss", down_pct=100)
    time.sleep(0.2)
    drain(one)
    one.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert one.recv_match(blocking=True, timeout=1.0) is None
    assert swarm.vehicle(1).armed


def test_latency_delays_replies_by_at_least_twice_the_one_way_latency(gcs):
    swarm, (one, _) = gcs
    swarm.inject(1, "latency", latency_ms=200)
    time.sleep(0.3)
    drain(one)
    start = time.monotonic()
    assert command(one, 1, 31000) == M.MAV_RESULT_UNSUPPORTED
    assert time.monotonic() - start >= 0.4
    assert any("fault latency (latency_ms=200)" in text for _, _, text in swarm.events())


def test_reboot_goes_silent_then_boots_disarmed_and_refuses_a_reboot_when_armed(gcs):
    swarm, (one, _) = gcs
    assert command(one, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(one, 1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_DENIED
    assert command(one, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    swarm.inject(1, "reboot", duration_s=1.5)
    assert "rebooting" in swarm.vehicle(1).faults
    drain(one)
    assert not heartbeat_within(one, 1.0)
    assert heartbeat_within(one, 3.0)
    position = one.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
    assert position.time_boot_ms < 2000  # a fresh boot
    texts = [text for _, sid, text in swarm.events() if sid == 1]
    assert texts.index("booted") > texts.index("rebooting (1.5 s silent)")
    assert not swarm.vehicle(1).armed and swarm.vehicle(1).faults == ()


def test_low_battery_returns_to_launch_and_lands(gcs):
    swarm, (one, _) = gcs
    assert command(one, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(one, 1, M.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == M.MAV_RESULT_ACCEPTED
    swarm.wait_until(lambda t: t[0].mode == "AUTO.LOITER" and t[0].altitude_m > 4.8, 10, "takeoff")
    one.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, float("nan"),
                             473978320, 85455940, 493.0)  # 10 m north of home, 5 m up
    swarm.wait_until(lambda t: t[0].pos_ned_m[0] > 9.0, 10, "reposition 10 m north")
    swarm.inject(1, "low_battery", remaining=0.06)
    swarm.wait_until(lambda t: t[0].mode == "AUTO.RTL", 2, "low-battery return")
    swarm.wait_until(lambda t: t[0].altitude_m > 7.5, 5, "climb to RTL_RETURN_ALT")
    home = swarm.wait_until(lambda t: not t[0].armed, 30, "landing at home and disarming")[0]
    assert home.landed and home.pos_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.6)
    assert any("Critical battery level" in text for _, _, text in swarm.events())


def test_refused_arming_is_denied_with_the_reason_in_a_statustext(gcs):
    swarm, (one, two) = gcs
    swarm.inject(1, "refuse_arming", reason="accelerometer not calibrated")
    texts: list[str] = []
    assert command(one, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, texts=texts) == M.MAV_RESULT_DENIED
    assert texts == ["Arming denied: accelerometer not calibrated"]
    assert command(two, 2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert not swarm.vehicle(1).armed and swarm.vehicle(2).armed


def test_frozen_telemetry_keeps_reporting_the_old_position_while_truth_climbs(gcs):
    swarm, (one, _) = gcs
    swarm.inject(1, "telemetry_freeze")
    assert command(one, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(one, 1, M.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == M.MAV_RESULT_ACCEPTED
    swarm.wait_until(lambda t: t[0].altitude_m > 3.0, 10, "climbing")
    drain(one)
    reported = one.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
    assert abs(reported.alt - 488_000) < 100  # mm AMSL: still on the ground in telemetry
    swarm.inject(1, "telemetry_unfreeze")
    time.sleep(0.2)
    drain(one)
    # AMSL, not relative_alt: that one follows PX4's home-altitude corrections after take-off
    assert one.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2).alt > 491_000
