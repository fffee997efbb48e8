"""The real MAVSDK 4 client flies the emulator over UDP loopback; flights are judged on the emulator's truth."""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import mavsdk
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sim_stub import Swarm

# Faster PX4 climb/descent than the defaults, to keep the file short (still PX4 parameters). These tests check the
# MAVSDK contract against tight truth tolerances: they fly the "fast" response (no estimate errors) whatever the
# emulator's default.
FAST = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 1.0, "MIS_TAKEOFF_ALT": 5.0}

mavsdk.log_subscribe(lambda *args: True)  # silence MAVSDK's stdout log (process-global)


@dataclass
class Drone:
    """One vehicle as the MAVSDK ground station sees it."""

    system: Any
    telemetry: TelemetryAsync
    action: ActionAsync
    offboard: OffboardAsync


async def latest(gen: AsyncIterator[Any]) -> Any:
    """Next value of a MAVSDK subscription, then close it."""
    try:
        return await asyncio.wait_for(anext(gen), 5)
    finally:
        await gen.aclose()


async def wait_value(make_gen: Callable[[], AsyncIterator[Any]], predicate: Callable[[Any], bool],
                     timeout_s: float) -> Any:
    """First value of a subscription satisfying predicate (TimeoutError otherwise)."""
    gen = make_gen()
    try:
        async with asyncio.timeout(timeout_s):
            async for value in gen:
                if predicate(value):
                    return value
    finally:
        await gen.aclose()
    raise AssertionError("subscription ended")


@asynccontextmanager
async def ground_station(swarm: Swarm, timeout_s: float = 3.0) -> AsyncIterator[dict[int, Drone]]:
    """One MAVSDK GROUND_STATION with one udpin per vehicle; yields the discovered drones by system id."""
    asyncio.get_running_loop().set_default_executor(concurrent.futures.ThreadPoolExecutor(32))
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as gcs:
        for port in swarm.gcs_ports:
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
        found: dict[int, Any] = {}
        new = gcs.on_new_system()
        try:
            async with asyncio.timeout(timeout_s):
                async for _ in new:
                    for system in await gcs.get_systems():
                        if await system.is_connected() and await system.has_autopilot():
                            found[await system.get_system_id()] = system
                    if len(found) == swarm.config.count:
                        break
        finally:
            await new.aclose()
        yield {sid: Drone(s, TelemetryAsync(s), ActionAsync(s), OffboardAsync(s)) for sid, s in found.items()}



async def wait_truth(swarm: Swarm, system_id: int, predicate, timeout_s: float, what: str):
    """Poll one vehicle's truth without blocking the event loop."""
    return (await asyncio.to_thread(
        swarm.wait_until, lambda truth: predicate(truth[system_id - 1]), timeout_s, what))[system_id - 1]


async def take_off(swarm: Swarm, drone: Drone, system_id: int) -> None:
    await drone.action.arm()
    await drone.action.takeoff()
    await wait_truth(swarm, system_id, lambda t: t.altitude_m > 4.8 and t.mode == "AUTO.LOITER"
                     and abs(t.vel_ned_mps[2]) < 0.1, 15, "takeoff to 5 m")


@asynccontextmanager
async def one_airborne(make_swarm) -> AsyncIterator[tuple[Swarm, Drone]]:
    """A one-vehicle swarm, its MAVSDK ground station, and the vehicle hovering at 5 m."""
    swarm = make_swarm(1, params=FAST, response="fast")
    async with ground_station(swarm) as drones:
        await take_off(swarm, drones[1], 1)
        yield swarm, drones[1]


async def test_four_vehicles_discovered_by_system_id_and_healthy(make_swarm):
    swarm = make_swarm(4)
    async with ground_station(swarm, timeout_s=3.0) as drones:
        assert sorted(drones) == [1, 2, 3, 4]
        for drone in drones.values():
            health = await wait_value(drone.telemetry.subscribe_health,
                                      lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 5)
            assert health.is_local_position_ok
            assert await latest(drone.telemetry.subscribe_flight_mode()) == FlightMode.HOLD
            assert not await latest(drone.telemetry.subscribe_armed())


async def test_takeoff_then_offboard_velocity_moves_truth_at_commanded_velocity(make_swarm):
    swarm = make_swarm(2, params=FAST, response="fast")
    async with ground_station(swarm) as drones:
        drone = drones[1]
        await take_off(swarm, drone, 1)
        assert 4.8 < swarm.vehicle(1).altitude_m < 5.3
        await drone.offboard.set_velocity_ned(VelocityNedYaw(2.0, -1.0, 0.0, 0.0))
        await drone.offboard.start()
        await asyncio.sleep(2.0)  # past the acceleration phase
        before = swarm.vehicle(1)
        await asyncio.sleep(2.0)
        after = swarm.vehicle(1)
        assert after.mode == "OFFBOARD"
        assert after.vel_ned_mps == pytest.approx((2.0, -1.0, 0.0), abs=0.1)
        dt = after.time_s - before.time_s
        assert (after.pos_ned_m[0] - before.pos_ned_m[0]) / dt == pytest.approx(2.0, abs=0.15)
        assert (after.pos_ned_m[1] - before.pos_ned_m[1]) / dt == pytest.approx(-1.0, abs=0.15)
        assert after.setpoints_received > 60  # MAVSDK streams at >= 20 Hz
        other = swarm.vehicle(2)
        assert other.landed and not other.armed and other.pos_ned_m == pytest.approx((0.0, 3.0, 0.0))


async def test_offboard_loss_holds_position_and_mavsdk_reports_hold(make_swarm):
    async with one_airborne(make_swarm) as (swarm, drone):
        await drone.offboard.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        await asyncio.sleep(1.5)
        swarm.inject(1, "packet_loss", up_pct=100)  # setpoints stop reaching the vehicle; telemetry still flows
        await wait_truth(swarm, 1, lambda t: t.mode == "AUTO.LOITER", 3, "offboard loss failsafe")
        times = {text: t for t, _, text in swarm.events()}
        assert 0.8 < times["mode OFFBOARD -> AUTO.LOITER"] - times["fault packet_loss (up_pct=100)"] < 2.0
        await asyncio.sleep(1.5)  # braking
        stopped = swarm.vehicle(1)
        await asyncio.sleep(2.0)
        still = swarm.vehicle(1)
        assert math.hypot(*still.vel_ned_mps[:2]) < 0.1
        assert still.pos_ned_m == pytest.approx(stopped.pos_ned_m, abs=0.2)
        assert still.altitude_m == pytest.approx(5.0, abs=0.3)
        assert await wait_value(drone.telemetry.subscribe_flight_mode, lambda m: m == FlightMode.HOLD, 3)
        assert any("offboard lost" in text for _, _, text in swarm.events())


async def test_land_then_auto_disarm(make_swarm):
    async with one_airborne(make_swarm) as (swarm, drone):
        await drone.action.land()
        landed = await wait_truth(swarm, 1, lambda t: not t.armed, 15, "auto-disarm after landing")
        assert landed.landed and landed.altitude_m == pytest.approx(0.0, abs=0.01)
        assert not await wait_value(drone.telemetry.subscribe_armed, lambda armed: not armed, 3)
        assert not await latest(drone.telemetry.subscribe_in_air())


async def test_arming_refused_before_gps_lock_with_reason(make_swarm):
    swarm = make_swarm(1, gps_lock_delay_s=600)
    async with ground_station(swarm) as drones:
        drone = drones[1]
        texts = drone.telemetry.subscribe_status_text()
        first_text = asyncio.create_task(anext(texts))
        await asyncio.sleep(0.2)  # the subscription is live once the generator runs
        with pytest.raises(ActionError) as refused:
            await drone.action.arm()
        assert refused.value.result.name == "COMMAND_DENIED"
        text = await asyncio.wait_for(first_text, 5)
        await texts.aclose()
        assert "GPS" in text.text
        assert not swarm.vehicle(1).armed
        assert not (await latest(drone.telemetry.subscribe_health())).is_armable


async def test_kill_drops_the_vehicle(make_swarm):
    async with one_airborne(make_swarm) as (swarm, drone):
        await drone.action.kill()
        falling = swarm.vehicle(1)
        assert not falling.armed
        down = await wait_truth(swarm, 1, lambda t: t.landed, 5, "falling to the ground")
        assert down.altitude_m == pytest.approx(0.0, abs=0.01) and falling.altitude_m > 4.0


async def test_fault_of_one_vehicle_leaves_the_others_flying(make_swarm):
    swarm = make_swarm(3, params=FAST, response="fast")
    async with ground_station(swarm) as drones:
        await asyncio.gather(*(take_off(swarm, drones[i], i) for i in (1, 2, 3)))
        swarm.inject(2, "gps_loss")
        down = await wait_truth(swarm, 2, lambda t: not t.armed, 15, "GPS-loss failsafe landing")
        assert down.landed
        for sid in (1, 3):
            truth = swarm.vehicle(sid)
            assert truth.armed and truth.mode == "AUTO.LOITER" and truth.altitude_m == pytest.approx(5.0, abs=0.3)
        assert (await latest(drones[1].telemetry.subscribe_gps_info())).num_satellites > 0
        assert (await latest(drones[2].telemetry.subscribe_gps_info())).num_satellites == 0
