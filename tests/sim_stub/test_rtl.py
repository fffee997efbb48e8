"""The emulator's return-to-launch climb against PX4's (``rtl.csv``): PX4's RtlDirect sets the climb's setpoint
once, at the position where the return began, and holds it while it climbs to RTL_RETURN_ALT."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_stub import SwarmConfig, SwarmEngine
from tests.sitl_data import load

DT_S = 0.01


def px4_climb_stray_m() -> float:
    """Largest horizontal distance (m) of PX4's estimated position from where its RTL began, during the climb."""
    rec = load("rtl.csv")
    rtl = np.flatnonzero(rec["mode"] == "AUTO_RTL")
    start = rtl[0]
    top = start + int(np.argmax(rec["rel_alt"][rtl] >= rec["rel_alt"][rtl].max() - 1.0))
    ne = np.column_stack((rec["n"], rec["e"]))
    return float(np.linalg.norm(ne[start:top] - ne[start], axis=1).max())


def test_the_rtl_climb_holds_where_the_return_began_as_px4_does() -> None:
    """Four vehicles flown 10-14 m from home in OFFBOARD, held, then RTL (estimate errors on): while they climb, each one's
    estimated position stays near where the return began, as PX4's does (0.6 m over a 27 m climb); a climb that
    followed the vehicle let the EKF's velocity error carry it away (0.3 m/s over a 20 s climb)."""
    px4_m = px4_climb_stray_m()
    assert 0.2 < px4_m < 1.0, px4_m  # the recording: a hold, not a drift
    engine = SwarmEngine(SwarmConfig(count=4, response="px4", seed=5, layout_ne_m=[(0, 0), (0, 8), (8, 0), (8, 8)]))
    t = engine.now_s()

    def tick() -> None:
        nonlocal t
        t += DT_S
        engine.tick(t, DT_S)

    def command(v, cmd: int, *params: float) -> None:
        v.handle(mavlink.MAVLink_command_long_message(v.system_id, 1, cmd, 0, *params, *[0.0] * (7 - len(params))), t)

    tick()  # GPS lock: home set
    for v in engine.vehicles:
        command(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        command(v, mavlink.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7)
    for _ in range(int(8.0 / DT_S)):
        tick()
    for k in range(int(8.0 / DT_S)):  # 2 m/s north for 8 s
        for v in engine.vehicles:
            if k % 5 == 0:
                v.handle(mavlink.MAVLink_set_position_target_local_ned_message(
                    0, v.system_id, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x5C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0), t)
            if v.mode != "OFFBOARD":
                command(v, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
        tick()
    for v in engine.vehicles:  # then hold, as the recording's vehicle did before its return
        command(v, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0)
    for _ in range(int(8.0 / DT_S)):
        tick()
    assert [v.mode for v in engine.vehicles] == ["AUTO.LOITER"] * 4
    for v in engine.vehicles:
        command(v, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    began = np.array([v.pos_local_m[:2] for v in engine.vehicles])
    stray = np.zeros(len(engine.vehicles))
    for _ in range(int(40.0 / DT_S)):
        tick()
        for i, v in enumerate(engine.vehicles):
            if v.rtl_phase == "climb":
                stray[i] = max(stray[i], float(np.linalg.norm(v.pos_local_m[:2] - began[i])))
    assert all(v.rtl_phase != "climb" for v in engine.vehicles)  # every climb ended within the 40 s
    assert np.all(np.linalg.norm(began, axis=1) > 10.0), began  # far from home: the return's leg is long
    assert stray.max() <= max(1.0, 1.5 * px4_m), (stray, px4_m)
