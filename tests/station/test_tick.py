"""The control tick without any link: pure inputs (time, telemetry, formation state) -> setpoints, failsafe
actions and the frame the station keeps and logs. The demo mission's square: leaders 1, 2, 3, follower 4."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.engine.failsafe import FailsafeKind, FailsafeMonitor
from groundstation.engine.guidance import Guidance
from groundstation.engine.response_monitor import ResponseMonitor
from groundstation.engine.tick import ControlTick, TickInput, TickOutput
from groundstation.link.telemetry import VehicleTelemetry
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from tests.flight.harness import MISSIONS

PLAN = flight_plan(load_mission(MISSIONS / "demo.yaml"))
IDS = list(PLAN.system_ids)
SLOTS_NE = {1: (0.0, 0.0), 2: (0.0, 5.0), 3: (-5.0, 0.0), 4: (-5.0, 5.0)}  # the square at the start, 5 m above
PERIOD_S = 1.0 / PLAN.rate_hz


def tel(sid: int, at_s: float, pos: tuple[float, float] | None = None, vel=(0.0, 0.0, 0.0)) -> VehicleTelemetry:
    """Vehicle ``sid`` in OFFBOARD, 5 m up at ``pos`` (default: its slot), its last position from ``at_s``."""
    north, east = SLOTS_NE[sid] if pos is None else pos
    return VehicleTelemetry(
        system_id=sid, connected=True, pos_ned_m=np.array([north, east, -5.0]), vel_ned_mps=np.array(vel, float),
        yaw_deg=0.0, position_time_s=at_s, armed=True, flight_mode="OFFBOARD", landed_state="IN_AIR", in_air=True,
        health_ok=True, health_detail="", battery_pct=90.0, gps_fix="FIX_3D", gps_satellites=10, home=None,
        last_status_text="", height_m=5.0,
    )  # fmt: skip


@pytest.fixture
def tick() -> ControlTick:
    """A tick whose formation just started from the square's slots (as ``Station`` starts one)."""
    guidance = Guidance(PLAN)
    leaders = {IDS[i] for i in PLAN.leader_indices}
    control = ControlTick(PLAN, IDS, guidance, FailsafeMonitor(PLAN, IDS, leaders),
                          ResponseMonitor(IDS, guidance.vehicle_model, PERIOD_S), allowed_delay_s=0.2)  # fmt: skip
    guidance.begin(np.array([[*SLOTS_NE[i], -5.0] for i in IDS]), np.zeros((len(IDS), 3)), mission=False)
    return control


def run(control: ControlTick, now_s: float, *, formation: bool = True, **telemetry: VehicleTelemetry) -> TickOutput:
    """One tick at ``now_s``, every vehicle fresh on its slot but those given (``v4=tel(4, ...)``)."""
    fleet = {i: telemetry.get(f"v{i}", tel(i, now_s)) for i in IDS}
    return control(TickInput(now_s, PERIOD_S, 0.002, fleet, frozenset(IDS), formation, advancing=False))


def test_a_stale_follower_is_dropped_and_sent_a_zero_setpoint_the_others_fly_on(tick: ControlTick) -> None:
    run(tick, 10.0)
    # its last position 2.05 s old (stale: limits.stale_after_s 1 s), 1 m off its slot: the law would move it
    out = run(tick, 10.05, v4=tel(4, 8.0, pos=(-4.0, 5.0)))
    assert [(a.kind, a.system_id) for a in out.actions] == [(FailsafeKind.DROP, 4)]
    assert [s.system_id for s in out.setpoints] == IDS  # this tick still reaches it, with zero velocity
    assert out.setpoints[3].vel_ned_mps == (0.0, 0.0, 0.0)
    assert out.log["streaming"] == [1, 2, 3] and out.frame.formation_active


def test_a_stale_leader_makes_every_vehicle_hold_and_stops_the_formation(tick: ControlTick) -> None:
    run(tick, 10.0)
    off = {f"v{i}": tel(i, 8.0 if i == 1 else 10.05, pos=(SLOTS_NE[i][0] + 1.0, SLOTS_NE[i][1])) for i in IDS}
    out = run(tick, 10.05, **off)  # all 1 m off their slots, leader 1 stale
    assert [(a.kind, a.system_id) for a in out.actions] == [(FailsafeKind.HOLD_ALL, 1)]
    assert all(s.vel_ned_mps == (0.0, 0.0, 0.0) for s in out.setpoints)
    assert out.log["streaming"] == [] and not out.frame.formation_active


def test_the_safety_filter_changes_the_command_of_a_vehicle_rushing_at_another(tick: ControlTick) -> None:
    run(tick, 10.0)
    out = run(tick, 10.05, v4=tel(4, 10.05, pos=(-5.0, 2.0), vel=(0.0, -3.0, 0.0)))  # 2 m east of 3, at it
    assert out.guidance is not None and out.guidance.safety is not None
    assert out.guidance.safety.modified[[2, 3]].all()
    east_3, east_4 = out.setpoints[2].vel_ned_mps[1], out.setpoints[3].vel_ned_mps[1]
    # the law alone changes a command by at most max_accel * dt per tick (from zero here): the filter pushed
    # them apart, 4 against its own motion
    law_step_mps = PLAN.vehicle_model.max_accel_mps2 * PERIOD_S
    assert east_3 < -law_step_mps and east_4 > law_step_mps


def test_every_tick_gives_a_frame_for_the_log(tick: ControlTick) -> None:
    out = run(tick, 10.0)
    log = out.log
    assert log["ids"] == IDS and log["formation"] == "square" and log["lateness_s"] == 0.002
    np.testing.assert_array_equal(log["pos_ned_m"], [[*SLOTS_NE[i], -5.0] for i in IDS])
    np.testing.assert_array_equal(log["cmd_ned_mps"], [s.vel_ned_mps for s in out.setpoints])
    np.testing.assert_allclose(log["slots_ned_m"], [SLOTS_NE[i] for i in IDS])
    assert log["min_separation_m"] == pytest.approx(5.0) and log["formation_error_m"] == pytest.approx(0.0)
    assert out.frame.time_s == 10.0 and not out.frame.formation_settled  # mission time does not run


def test_out_of_formation_a_tick_sends_nothing_and_logs_no_command(tick: ControlTick) -> None:
    out = run(tick, 10.0, formation=False)
    assert out.setpoints == () and out.actions == () and out.guidance is None
    assert out.log["cmd_ned_mps"] is None and out.frame.slot_error_m is None
