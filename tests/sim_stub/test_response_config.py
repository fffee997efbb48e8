"""Choosing the velocity response per vehicle (SwarmConfig.response, `--response`), and the estimate errors in
what the engine reports versus its truth. The engine is ticked by hand on an injected clock: no sockets."""

from __future__ import annotations

import os
import subprocess
import sys

import click
import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_stub import SwarmConfig, SwarmEngine, kinematics
from sim_stub.cli import _response

M = mavlink


def test_response_is_one_for_all_or_per_system_id_with_0_for_the_others():
    assert SwarmConfig(count=3).responses() == [kinematics.DEFAULT_RESPONSE] * 3
    assert SwarmConfig(count=3, response="px4").responses() == ["px4"] * 3
    mixed = SwarmConfig(count=3, system_id_offset=10, response={0: "px4", 12: "fast"})
    assert mixed.responses() == ["px4", "fast", "px4"]
    assert mixed.response_arg() == "px4,12=fast"
    only = SwarmConfig(count=2, response={2: "px4"})
    assert only.responses() == [kinematics.DEFAULT_RESPONSE, "px4"] and only.response_arg() == "2=px4"
    with pytest.raises(ValueError, match="unknown system id"):
        SwarmConfig(count=2, response={3: "px4"}).responses()
    with pytest.raises(ValueError, match="unknown response"):
        SwarmConfig(count=2, response="slow").responses()


def test_cli_response_option_parses_the_same_forms():
    assert _response("fast") == "fast"
    assert _response("1=fast,3=px4") == {1: "fast", 3: "px4"}
    assert _response("px4, 2=fast") == {0: "px4", 2: "fast"}
    for bad in ("slow", "x=px4", "1=px4,1=fast"):
        with pytest.raises(click.BadParameter):
            _response(bad)
    result = subprocess.run([sys.executable, "-m", "sim_stub", "--response", "7=px4", "-n", "2"],
                            capture_output=True, text=True, timeout=30, check=False)
    assert result.returncode == 2 and "unknown system id" in result.stderr and "Traceback" not in result.stderr
    # the option's environment variable (for emulators started by other tools)
    result = subprocess.run([sys.executable, "-m", "sim_stub", "-n", "2"], capture_output=True, text=True,
                            timeout=30, check=False, env={**os.environ, "SIM_STUB_RESPONSE": "slow"})
    assert result.returncode == 2 and "SIM_STUB_RESPONSE" not in result.stdout and "slow" in result.stderr


def fly_offboard(config: SwarmConfig, vel_ned: tuple[float, float, float], seconds: float,
                 takeoff_s: float = 6.0) -> tuple[SwarmEngine, list[list[tuple]]]:
    """Arm, take off, then stream a velocity setpoint in OFFBOARD; returns the engine and each tick's
    (truth velocity, reported velocity, truth down, reported altitude AMSL) per vehicle during the offboard part."""
    engine = SwarmEngine(config)
    t, dt = engine.now_s(), 0.01  # the vehicles booted at the engine's clock: the injected one starts there
    takeoff_s += t

    def tick() -> None:
        nonlocal t
        t += dt
        engine.tick(t, dt)

    tick()  # GPS lock: home set
    for v in engine.vehicles:
        v.handle(M.MAVLink_command_long_message(v.system_id, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), t)
        v.handle(M.MAVLink_command_long_message(v.system_id, 1, 22, 0, *[float("nan")] * 7), t)
    while t < takeoff_s:
        tick()
    samples: list[list[tuple]] = []
    for i in range(int(seconds / dt)):
        for v in engine.vehicles:
            if i % 5 == 0:  # 20 Hz setpoints
                v.handle(M.MAVLink_set_position_target_local_ned_message(
                    0, v.system_id, 1, M.MAV_FRAME_LOCAL_NED, 0x5C7, 0, 0, 0, *vel_ned, 0, 0, 0, 0, 0), t)
            if v.mode != "OFFBOARD":
                v.handle(M.MAVLink_command_long_message(v.system_id, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0), t)
        tick()
        truth = engine.truth(t)
        samples.append([(tr.vel_ned_mps, v.report.vel_ned_mps, tr.pos_ned_m[2], v.report.alt_m)
                        for tr, v in zip(truth, engine.vehicles)])
    return engine, samples


def test_px4_and_fast_vehicles_in_one_swarm_and_estimate_errors_only_in_what_px4_ones_report():
    config = SwarmConfig(count=2, response={0: "px4", 2: "fast"}, seed=4)
    engine, samples = fly_offboard(config, (2.0, 0.0, 0.0), 1.0)
    assert [v.mode for v in engine.vehicles] == ["OFFBOARD", "OFFBOARD"]
    after_1s = samples[-1]
    truth_px4, truth_fast = after_1s[0][0], after_1s[1][0]
    assert truth_fast[0] > 1.9  # fast: there in ~1 s
    assert 1.0 < truth_px4[0] < 1.8  # PX4: ~70 % within 1 s, then creeps
    # the px4 vehicle reports its estimate, the fast one the truth
    reported_px4 = np.array([s[0][1] for s in samples])
    true_px4 = np.array([s[0][0] for s in samples])
    assert np.max(np.abs(reported_px4 - true_px4)) > 0.02
    assert all(s[1][0] == pytest.approx(s[1][1]) for s in samples)
    # and flies on it: the reported (estimated) velocity is what tracks the setpoint
    assert engine.vehicles[0].report.vel_ned_mps[2] == pytest.approx(0.0, abs=0.15)


def test_estimate_errors_are_deterministic_per_vehicle_and_can_be_switched():
    def reports(**config) -> np.ndarray:
        _, samples = fly_offboard(SwarmConfig(**config), (0.0, 0.0, 0.0), 1.0, takeoff_s=4.0)
        return np.array([[s[i][1] for i in range(len(s))] for s in samples])

    a = reports(count=2, response="px4", seed=11)
    b = reports(count=2, response="px4", seed=11)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, 0], a[:, 1])  # each vehicle its own errors
    wider = reports(count=3, response="px4", seed=11)
    assert np.array_equal(wider[:, :2], a)  # a vehicle's errors do not depend on the rest of the swarm
    off = reports(count=1, response="px4", estimate_errors=False)
    truth_off = fly_offboard(SwarmConfig(count=1, response="px4", estimate_errors=False), (0, 0, 0), 1.0, 4.0)[1]
    assert np.allclose(off[:, 0], [s[0][0] for s in truth_off])
    fast_on = fly_offboard(SwarmConfig(count=1, response="fast", estimate_errors=True, seed=1), (0, 0, 0), 1.0, 4.0)[1]
    assert not np.allclose([s[0][1] for s in fast_on], [s[0][0] for s in fast_on])


def test_auto_modes_shape_their_setpoints_but_still_fly_through_the_px4_loop():
    engine = SwarmEngine(SwarmConfig(count=1, response="px4", estimate_errors=False, params={"MIS_TAKEOFF_ALT": 5.0}))
    t, dt = engine.now_s() + 0.01, 0.01
    start = t
    engine.tick(t, dt)
    v = engine.vehicles[0]
    v.handle(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), t)
    v.handle(M.MAVLink_command_long_message(1, 1, 22, 0, *[float("nan")] * 7), t)
    climb = []
    while t < start + 15.0:
        t += dt
        engine.tick(t, dt)
        climb.append(-engine.truth(t)[0].vel_ned_mps[2])
    assert v.mode == "AUTO.LOITER" and engine.truth(t)[0].altitude_m == pytest.approx(5.0, abs=0.3)
    rate = np.diff(climb) / dt
    assert max(climb) == pytest.approx(1.5, abs=0.15)  # MPC_TKO_SPEED
    assert np.max(rate) < 4.0 + 0.5  # the setpoint ramps at MPC_ACC_UP_MAX
