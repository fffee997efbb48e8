"""The fleet link against the emulator: the real MAVSDK 4 client over UDP loopback, judged by ground truth.

One emulated swarm (system ids 11-14, so ids are not 1..n) serves the module; each test opens its own
MavsdkFleetLink and flies a vehicle no other test flies, so the tests stay independent.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from groundstation.core.frames import GeodeticOrigin
from groundstation.errors import CommandRefused, LinkError
from groundstation.events import Event
from groundstation.link import MavsdkFleetLink, VehicleLinkSpec
from sim_stub import Swarm, VehicleTruth, free_port_blocks, free_udp_ports

LAYOUT_NE_M = [(0.0, 0.0), (4.0, 0.0), (0.0, 6.0), (-5.0, 3.0)]  # distinct, so a mix-up shows


@pytest.fixture(scope="module")
def swarm() -> Iterator[Swarm]:
    gcs, vehicles = free_port_blocks(4)
    with Swarm(
        count=4, gcs_base_port=gcs, vehicle_base_port=vehicles, system_id_offset=10, layout_ne_m=LAYOUT_NE_M,
        response="fast",  # the link, not the dynamics, is under test: a responsive vehicle without EKF errors
    ) as swarm:
        yield swarm


def specs_of(swarm: Swarm) -> list[VehicleLinkSpec]:
    return [
        VehicleLinkSpec(sid, f"udpin://127.0.0.1:{port}")
        for sid, port in zip(swarm.system_ids, swarm.gcs_ports)
    ]


def origin_of(swarm: Swarm) -> GeodeticOrigin:
    """The emulator's truth frame: around its first vehicle's home."""
    home = swarm.config.home
    return GeodeticOrigin(home.lat_deg, home.lon_deg, home.alt_m)


async def truth_until(
    swarm: Swarm, system_id: int, test: Callable[[VehicleTruth], bool], timeout_s: float, what: str
) -> VehicleTruth:
    """Poll the emulator's truth of one vehicle without blocking the event loop."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not test(truth := swarm.vehicle(system_id)):
        assert loop.time() < deadline, f"vehicle {system_id}: {what} not reached in {timeout_s} s: {truth}"
        await asyncio.sleep(0.1)
    return truth


async def setpoints_stop_arriving(swarm: Swarm, system_id: int, timeout_s: float) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    before = swarm.vehicle(system_id).setpoints_received
    while True:
        await asyncio.sleep(0.3)
        now = swarm.vehicle(system_id).setpoints_received
        if now == before:
            return
        assert loop.time() < deadline, f"vehicle {system_id} still receives setpoints"
        before = now


async def take_off(fleet: MavsdkFleetLink, swarm: Swarm, system_id: int, altitude_m: float) -> None:
    await fleet.arm(system_id)
    assert swarm.vehicle(system_id).armed
    await fleet.takeoff(system_id, altitude_m)
    await truth_until(swarm, system_id, lambda t: t.altitude_m > altitude_m - 0.3, 20, "takeoff altitude")


async def test_vehicles_are_matched_by_system_id_and_strangers_ignored(
    swarm: Swarm, capfd: pytest.CaptureFixture[str]
) -> None:
    # a stranger (system id 21) far away sends to vehicle 11's port, as PX4 instances >= 10 share 14549
    stranger_port = free_udp_ports(1)
    with Swarm(
        count=1,
        gcs_base_port=swarm.gcs_ports[0],
        vehicle_base_port=stranger_port,
        system_id_offset=20,
        layout_ne_m=[(60.0, 60.0)],
    ):
        shuffled = [specs_of(swarm)[i] for i in (2, 0, 3, 1)]
        async with MavsdkFleetLink(shuffled, origin=origin_of(swarm)) as fleet:
            await fleet.connect(timeout_s=10, require_healthy=True)
            assert sorted(fleet.all_telemetry()) == [11, 12, 13, 14]
            for _ in range(5):  # positions stay each vehicle's own while the stranger streams
                fleet_now = fleet.all_telemetry()
                for truth in swarm.truth():
                    telemetry = fleet_now[truth.system_id]
                    assert telemetry.pos_ned_m is not None
                    error_m = np.linalg.norm(telemetry.pos_ned_m - np.array(truth.pos_ned_m))
                    assert error_m < 0.5, (
                        f"vehicle {truth.system_id} at {telemetry.pos_ned_m}, truly {truth.pos_ned_m}"
                    )
                    assert telemetry.health_ok and telemetry.flight_mode == "HOLD" and not telemetry.armed
                await asyncio.sleep(0.1)
            with pytest.raises(LinkError, match="vehicle 21 is not in this fleet"):
                fleet.telemetry(21)
    assert capfd.readouterr().out == ""  # MAVSDK's own logging would clutter the operator's terminal


async def test_default_origin_is_the_first_vehicles_home(swarm: Swarm) -> None:
    async with MavsdkFleetLink(specs_of(swarm)[1:]) as fleet:  # vehicle 12 first: its home is 4 m north of 11's
        await fleet.connect(timeout_s=10)
        assert fleet.origin is not None
        for truth in swarm.truth()[1:]:
            expected_m = np.array(truth.pos_ned_m) - np.array([4.0, 0.0, 0.0])
            assert np.linalg.norm(fleet.telemetry(truth.system_id).pos_ned_m - expected_m) < 0.5


async def test_a_missing_vehicle_is_named_with_its_connection(swarm: Swarm) -> None:
    nobody = free_udp_ports(1)
    specs = [*specs_of(swarm), VehicleLinkSpec(15, f"udpin:127.0.0.1:{nobody}")]
    async with MavsdkFleetLink(specs) as fleet:
        with pytest.raises(LinkError, match=f"vehicle 15 not found on udpin://127.0.0.1:{nobody}"):
            await fleet.connect(timeout_s=3)
        assert fleet.telemetry(11).connected  # the others were found


async def test_a_second_station_on_the_same_ports_is_refused(swarm: Swarm) -> None:
    async with MavsdkFleetLink(specs_of(swarm)) as first:
        await first.connect(timeout_s=10)
        with pytest.raises(LinkError, match=f"UDP port {swarm.gcs_ports[0]} .* already in use"):
            async with MavsdkFleetLink(specs_of(swarm)):
                pass
        before_s = first.telemetry(11).position_time_s
        await first.wait_until(
            lambda t: t.position_time_s > before_s, 11, 2, "fresh position"
        )  # traffic kept


async def test_a_taken_port_is_refused_before_connecting() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("0.0.0.0", 0))
        port = squatter.getsockname()[1]
        with pytest.raises(LinkError, match=f"UDP port {port}"):
            async with MavsdkFleetLink([VehicleLinkSpec(1, f"udpin://127.0.0.1:{port}")]):
                pass


async def test_arm_takeoff_hold_land_confirmed_by_truth(swarm: Swarm) -> None:
    async with MavsdkFleetLink(specs_of(swarm)) as fleet:
        await fleet.connect(timeout_s=10, require_healthy=True)
        await take_off(fleet, swarm, 12, 3.0)
        await fleet.hold(12)
        assert swarm.vehicle(12).mode == "AUTO.LOITER"
        assert fleet.telemetry(12).in_air
        await fleet.land(12)
        await truth_until(swarm, 12, lambda t: t.landed and not t.armed, 30, "landed and disarmed")
        await fleet.wait_until(
            lambda t: not t.armed and t.landed_state == "ON_GROUND", 12, 5, "disarmed on ground"
        )


async def test_a_refused_arm_carries_the_vehicles_reason(swarm: Swarm) -> None:
    swarm.inject(13, "refuse_arming", reason="Preflight Fail: baro missing")
    events: list[Event] = []
    try:
        async with MavsdkFleetLink(specs_of(swarm), on_event=events.append) as fleet:
            await fleet.connect(timeout_s=10)
            with pytest.raises(CommandRefused) as refused:
                await fleet.arm(13)
        assert refused.value.system_id == 13 and refused.value.command == "arm"
        assert "Preflight Fail: baro missing" in refused.value.reason
        shown = [e for e in events if e.kind == "statustext" and e.system_id == 13]
        assert shown and "Preflight Fail: baro missing" in shown[-1].text and shown[-1].level == "error"
        assert not swarm.vehicle(13).armed
    finally:
        swarm.inject(13, "allow_arming")


async def test_kill_stops_the_motors_at_once(swarm: Swarm) -> None:
    async with MavsdkFleetLink(specs_of(swarm)) as fleet:
        await fleet.connect(timeout_s=10, require_healthy=True)
        await fleet.arm(13)
        await fleet.kill(13)
        await truth_until(swarm, 13, lambda t: not t.armed, 2, "motors off")
        await fleet.wait_until(lambda t: not t.armed, 13, 3, "shown disarmed")


async def test_offboard_velocity_moves_vehicles_while_another_link_is_down(swarm: Swarm) -> None:
    velocities = {11: (0.0, 1.0, 0.0), 14: (1.0, 0.0, 0.0)}  # NED m/s: 11 flies east, 14 north
    flyers = list(velocities)
    async with MavsdkFleetLink(specs_of(swarm)) as fleet:
        await fleet.connect(timeout_s=10, require_healthy=True)
        with pytest.raises(CommandRefused, match="no velocity setpoint sent yet"):
            await fleet.start_offboard(14)
        # 11 is primed long before start_offboard (pitfall 6: MAVSDK stops streaming after ~4 s)
        fleet.send_velocity_ned_nowait(11, (0.0, 0.0, 0.0), 0.0)
        assert await fleet.for_all(lambda sid: take_off(fleet, swarm, sid, 3.0), flyers) == {
            11: None,
            14: None,
        }
        await setpoints_stop_arriving(swarm, 11, timeout_s=8)  # MAVSDK gave up on the stale priming
        swarm.inject(13, "link_down")
        try:
            fleet.send_velocity_ned_nowait(14, velocities[14], 0.0)
            assert await fleet.for_all(fleet.start_offboard, flyers) == {11: None, 14: None}
            start = {sid: np.array(swarm.vehicle(sid).pos_ned_m) for sid in flyers}
            for _ in range(60):  # 3 s at 20 Hz, also to the vehicle whose link is down: it must not matter
                for sid, velocity in velocities.items():
                    fleet.send_velocity_ned_nowait(sid, velocity, 0.0)
                fleet.send_velocity_ned_nowait(13, (0.0, 0.0, 0.0), 0.0)
                await asyncio.sleep(0.05)
            for sid, velocity in velocities.items():
                truth = swarm.vehicle(sid)
                moved_m = np.array(truth.pos_ned_m) - start[sid]
                assert truth.mode == "OFFBOARD"
                assert np.dot(moved_m, velocity) > 2.0, f"vehicle {sid} moved {moved_m}"
                assert np.linalg.norm(moved_m - np.dot(moved_m, velocity) * np.array(velocity)) < 0.3
                assert np.linalg.norm(np.array(truth.vel_ned_mps) - velocity) < 0.2
                assert fleet.setpoint_age_s(sid) < 0.5
            await fleet.wait_until(lambda t: not t.connected, 13, 5, "vehicle 13 shown lost")

            await fleet.stop_offboard(14)
            assert swarm.vehicle(14).mode == "AUTO.LOITER"
            await asyncio.to_thread(fleet.halt_from_thread, [11])  # the station's watchdog path
            await truth_until(
                swarm,
                11,
                lambda t: t.mode == "AUTO.LOITER" and np.linalg.norm(t.vel_ned_mps) < 0.2,
                5,
                "halted",
            )
            assert await fleet.for_all(fleet.land, flyers) == {11: None, 14: None}
            for sid in flyers:
                await truth_until(swarm, sid, lambda t: t.landed and not t.armed, 30, "landed and disarmed")
            swarm.inject(13, "link_up")
            await fleet.wait_until(lambda t: t.connected, 13, 5, "vehicle 13 back")
        finally:
            swarm.inject(13, "link_up")


async def test_takeoff_altitude_survives_a_lossy_radio_and_is_read_back() -> None:
    """35 % of the packets lost both ways: the MIS_TAKEOFF_ALT exchange is retried and verified, never "refused"."""
    gcs, vehicles = free_port_blocks(1)
    with Swarm(count=1, gcs_base_port=gcs, vehicle_base_port=vehicles, seed=7) as lossy:
        events: list[Event] = []
        async with MavsdkFleetLink(specs_of(lossy), on_event=events.append) as fleet:
            await fleet.connect(timeout_s=10, require_healthy=True)
            await fleet.arm(1)
            lossy.inject(1, "packet_loss", up_pct=35, down_pct=35)
            for _ in range(4):
                try:
                    await fleet.takeoff(1, 4.0)  # not PX4's default 2.5 m: reaching 4 m proves the value landed
                    break
                except CommandRefused as exc:  # only a lost NAV_TAKEOFF may time out (the station retries it)
                    assert "TIMEOUT" in exc.reason, exc
            top = await truth_until(
                lossy, 1, lambda t: t.mode == "AUTO.LOITER" and t.altitude_m > 3.5, 40, "at 4 m"
            )
            assert top.altitude_m == pytest.approx(4.0, abs=0.3)
    ours = [e.text for e in events if e.text.startswith("vehicle 1: MIS_TAKEOFF_ALT")]
    assert all("4 m confirmed after" in text for text in ours), ours  # the tries are named when > 1


async def test_a_position_stream_below_what_the_loop_needs_is_warned_about(swarm: Swarm) -> None:
    events: list[Event] = []
    spec = specs_of(swarm)[2]  # vehicle 13: only listened to here
    async with MavsdkFleetLink([spec], origin=origin_of(swarm), on_event=events.append, telemetry_rate_hz=20.0) as fleet:
        await fleet.connect(timeout_s=10)
        engine = swarm.engine
        telemetry = engine.telemetry[engine.index_of(13)]
        # the vehicle's GLOBAL_POSITION_INT drops to 5 Hz (a congested radio, another GCS's SET_MESSAGE_INTERVAL)
        swarm.run_in_loop(lambda: telemetry.set_interval(33, 200_000, engine.now_s()))

        async def warned(needle: str) -> str:
            for _ in range(100):
                found = [e.text for e in events if e.system_id == 13 and needle in e.text]
                if found:
                    return found[-1]
                await asyncio.sleep(0.1)
            raise AssertionError(f"no event with {needle!r}: {[e.text for e in events]}")

        slow = await warned("position stream at")
        assert "below the 16 Hz the control loop needs" in slow and slow.startswith("vehicle 13")
        swarm.run_in_loop(lambda: telemetry.set_interval(33, 50_000, engine.now_s()))
        assert "back to" in await warned("position stream back to")
