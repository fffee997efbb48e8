"""The operator's keys fly real vehicles: the TUI as a client of a real station process (`groundstation serve`)
and its MAVSDK client, against sim_stub.

Every outcome is judged on the emulator's ground truth (or, for the link, on what the operator sees).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from textual.widgets import Button

from groundstation.core import make_formation
from groundstation.server.client import StationClient
from groundstation.tui import GroundStationApp
from groundstation.tui.fleet import FleetTable
from groundstation.tui.screens import ConfirmScreen
from groundstation.tui.status import StatusBar
from sim_stub.api import Swarm
from sim_stub.ports import free_port_blocks
from sim_stub.truth import VehicleTruth
from tests.processes import attached

ALTITUDE_M = 4.0
SPACING_M = 6.0
ROLES = ("leader", "leader", "leader", "follower")
MISSION = """
name: tui pilot
altitude_m: {altitude}
spacing_m: {spacing}
fleet:
{fleet}
limits: {{transition_s: 3}}
steps: {steps}
"""


def _mission(tmp_path: Path, gcs_ports: list[int], steps: str = "[takeoff, {formation: square}, {hold: 5}, land]",
             spacing_m: float = SPACING_M) -> Path:
    fleet = "\n".join(
        f"  - {{system_id: {i + 1}, connection: 'udpin://127.0.0.1:{port}', role: {ROLES[i]}}}"
        for i, port in enumerate(gcs_ports)
    )
    path = tmp_path / "mission.yaml"
    path.write_text(MISSION.format(altitude=ALTITUDE_M, spacing=spacing_m, fleet=fleet, steps=steps))
    return path


@contextlib.contextmanager
def parked_swarm(spacing_m: float = SPACING_M, **config: Any) -> Iterator[Swarm]:
    """Four vehicles parked on the slots of a square ``spacing_m`` wide (so forming up needs no crossing); no
    preflight auto-disarm meanwhile; ``config``: more SwarmConfig fields."""
    gcs_base, vehicle_base = free_port_blocks(4)
    half = spacing_m / 2
    with Swarm(
        count=4,
        gcs_base_port=gcs_base,
        vehicle_base_port=vehicle_base,
        layout_ne_m=[(half, -half), (half, half), (-half, -half), (-half, half)],
        params={"COM_DISARM_PRFLT": 120.0},
        **config,
    ) as s:
        yield s


@pytest.fixture
def swarm() -> Iterator[Swarm]:
    with parked_swarm() as s:
        yield s


async def _until(predicate: Callable[[], bool], timeout_s: float, what: str, station: StationClient) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            events = "\n".join(e.text for e in station.snapshot().events[-8:])
            raise AssertionError(f"not within {timeout_s:g} s: {what}; last events:\n{events}")
        await asyncio.sleep(0.1)


def _distances(points: np.ndarray) -> np.ndarray:
    """Sorted pairwise distances, (n (n - 1) / 2,)."""
    return np.sort([np.linalg.norm(a - b) for a, b in itertools.combinations(points, 2)])


def _in_shape(truth: list[VehicleTruth], shape: str, tolerance_m: float = 1.0) -> bool:
    """The vehicles' horizontal positions form ``shape`` (any place and heading) within ``tolerance_m``."""
    nominal = make_formation(shape, len(truth), SPACING_M, leaders=(0, 1, 2)).nominal
    actual = np.array([t.pos_ned_m[:2] for t in sorted(truth, key=lambda t: t.system_id)])
    return bool(np.max(np.abs(_distances(actual) - _distances(nominal))) < tolerance_m)


async def test_keys_arm_take_off_fly_a_picked_formation_and_kill_needs_a_second_key(swarm: Swarm, tmp_path: Path) -> None:
    async with attached(_mission(tmp_path, swarm.gcs_ports), tmp_path) as station:
        app = GroundStationApp(station)

        async def until(what: str, predicate: Callable[[list[VehicleTruth]], bool], timeout_s: float) -> None:
            await _until(lambda: predicate(swarm.truth()), timeout_s, what, station)

        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("c")
            await _until(lambda: station.check("arm") is None, 30, "connected and armable", station)
            await pilot.press("a")
            await until("all armed", lambda truth: all(t.armed for t in truth), 15)
            # As the operator does: press take-off once it is enabled (armed telemetry lags truth by a heartbeat).
            await _until(lambda: station.check("takeoff") is None, 10, "take-off possible", station)
            await pilot.press("t")
            await until(
                "all at altitude", lambda truth: min(t.altitude_m for t in truth) > ALTITUDE_M - 0.7, 45
            )
            await _until(lambda: station.check("formation_start") is None, 10, "formation possible", station)
            await pilot.press("f")
            await until("all in OFFBOARD", lambda truth: all(t.mode == "OFFBOARD" for t in truth), 15)
            await until("fleet in a square", lambda truth: _in_shape(truth, "square"), 60)
            await pilot.press("2")
            await until("fleet in a triangle", lambda truth: _in_shape(truth, "triangle"), 60)

            await pilot.press("down", "down", "down")  # select vehicle 4
            await pilot.press("K")
            await asyncio.sleep(1.5)
            v4 = swarm.vehicle(4)
            assert v4.armed and not v4.landed, "the kill key alone must not stop the motors"
            await pilot.press("y")
            await until("vehicle 4 killed", lambda truth: not truth[3].armed, 10)
            assert all(t.armed for t in swarm.truth()[:3])

            await pilot.press("q")  # airborne: asks first
            await pilot.pause(0.5)
            assert isinstance(app.screen, ConfirmScreen) and app.is_running
            await pilot.press("y")
            await _until(lambda: not app.is_running, 15, "the TUI closed", station)
        await until(
            "the others hold", lambda truth: all(t.mode == "AUTO.LOITER" and t.armed for t in truth[:3]), 10
        )


async def test_a_dropped_link_turns_its_row_lost(swarm: Swarm, tmp_path: Path) -> None:
    async with attached(_mission(tmp_path, swarm.gcs_ports), tmp_path) as station:
        app = GroundStationApp(station)
        async with app.run_test(size=(100, 30)) as pilot:
            connect = app.query_one("#fleet-connect", Button)
            await pilot.press("a")
            await pilot.pause(0.3)
            assert "not connected" in str(app.query_one(StatusBar).content)  # the key says why it did nothing
            assert not connect.disabled
            await pilot.click("#fleet-connect")
            await _until(lambda: station.check("arm") is None, 30, "connected", station)
            await pilot.pause(0.5)
            assert connect.disabled and connect.tooltip == "already connected"
            table = app.query_one(FleetTable)
            assert str(table.get_cell("3", "link")).startswith("ok")
            swarm.inject(3, "link_down")
            row3_lost = lambda: str(table.get_cell("3", "link")).startswith("lost")
            await _until(row3_lost, 15, "row 3 lost", station)
            assert str(table.get_cell("2", "link")).startswith("ok")


async def test_mission_runs_pauses_and_aborts_from_the_keys(swarm: Swarm, tmp_path: Path) -> None:
    async with attached(_mission(tmp_path, swarm.gcs_ports), tmp_path) as station:
        app = GroundStationApp(station)
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("c")
            await _until(lambda: station.check("mission_run") is None, 30, "mission can run", station)
            await pilot.press("m")
            climbing = lambda: min(t.altitude_m for t in swarm.truth()) > 2.0
            await _until(climbing, 45, "the mission took off (truth)", station)
            await pilot.press("p")
            await _until(lambda: station.snapshot().mission_state == "paused", 10, "paused", station)
            await pilot.pause(0.5)
            assert "mission paused" in str(app.query_one(StatusBar).content)
            await pilot.press("x")
            # (paused, they may already hold: wait for the abort itself, then judge the vehicles)
            await _until(lambda: station.snapshot().mission_state == "aborted", 15, "aborted", station)
            holding = lambda: all(t.mode == "AUTO.LOITER" and not t.landed for t in swarm.truth())
            await _until(holding, 15, "all vehicles hold in the air (truth)", station)
