"""The lockstep simulator: the real Station against the emulator's vehicles (SwarmEngine) in virtual time,
judged on the emulator's truth; the same outcomes as the real-time flights in tests/flight."""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import itertools
import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from groundstation.core.frames import GeodeticOrigin, geodetic_to_ned
from groundstation.mission.loader import load_mission
from groundstation.mission.schema import GotoStep, HoldStep, LandStep
from groundstation.sim.lockstep import Lockstep, LockstepFault, run_lockstep
from groundstation.sim.lockstep_link import NedConverter
from groundstation.sim.virtual_loop import Deadlock, run_virtual

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
HOLD = "AUTO.LOITER"  # PX4's HOLD mode


def mission(name: str):
    return load_mission(MISSIONS / name)


def speed(truth) -> float:
    return float(np.hypot(*truth.vel_ned_mps[:2]))


def failsafes(result) -> list[str]:
    return [e.text for e in result.events if e.kind == "failsafe"]


# -- the virtual-time loop -----------------------------------------------------------------------------------

def test_virtual_time_jumps_to_the_next_callback_and_refuses_threads() -> None:
    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        await asyncio.sleep(3600.0)
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(asyncio.sleep(10.0), 1.5)
        with pytest.raises(RuntimeError, match="no executor"):
            await asyncio.to_thread(print)
        return loop.time(), loop.time()

    threads = threading.active_count()
    now, _ = run_virtual(main())
    assert now == pytest.approx(3601.5)
    assert threading.active_count() == threads


def test_a_loop_waiting_on_nothing_is_a_deadlock() -> None:
    async def main() -> None:
        await asyncio.get_running_loop().create_future()

    with pytest.raises(Deadlock):
        run_virtual(main())


def test_a_timeout_re_armed_for_its_remainder_ends_at_its_deadline() -> None:
    """asyncio runs a timer up to its clock resolution early: a wait re-armed for the remainder (as
    TelemetryCache.wait_for) once spun for ever at one virtual instant (the downlink-loss flight's seed 3)."""

    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 1e-10
        while deadline - loop.time() > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.Event().wait(), deadline - loop.time())
        return loop.time(), deadline

    now, deadline = run_virtual(main(), start_s=13.1)
    assert now == deadline


def test_callbacks_spinning_at_one_instant_are_a_deadlock() -> None:
    async def main() -> None:
        while True:
            await asyncio.sleep(0)

    with pytest.raises(Deadlock, match="spinning at one instant"):
        run_virtual(main())


def test_positions_convert_with_the_same_maths_as_core_frames() -> None:
    origin = GeodeticOrigin(47.397742, 8.545594, 488.0)
    to_ned = NedConverter(origin)
    points = [(47.3978, 8.5457, 493.0), (47.3969, 8.5441, 480.5), (47.4012, 8.5502, 530.0)]
    for p in points:
        assert np.allclose(to_ned(*p), geodetic_to_ned(*p, origin), atol=1e-6)


# -- missions -----------------------------------------------------------------------------------------------

def test_demo_completes_in_lockstep_judged_on_truth() -> None:
    demo = mission("demo.yaml")
    threads = threading.active_count()
    result = run_lockstep(demo, seed=1)
    assert threading.active_count() == threads  # no watchdog, no executor, no emulator thread
    assert result.ok and result.mission.steps_done == len(demo.steps), result.mission
    assert result.min_separation_m >= demo.limits.min_separation_m
    assert result.min_obstacle_clearance_m > 0.0
    assert result.settled_formation_error_m is not None
    settled_in = set(result.formation_error_by_step)  # settled after each change: in the gotos and the hold
    assert {"goto (6, 2.5) m NE at 2 m/s", "goto (20, 2.5) m NE at 2 m/s", "hold 8 s"} <= settled_in, settled_in
    assert not any(step.startswith("formation") for step in settled_in), settled_in  # a transition never is
    assert result.landed_disarmed, result.final_truth
    assert all(t.landed and not t.armed for t in result.final_truth)
    assert result.simulated_s > 40.0 and result.truth_pos_ned_m.shape[1:] == (4, 3)


def test_same_seed_same_truth_and_another_seed_another() -> None:
    survey = mission("survey-line.yaml")
    runs = [run_lockstep(survey, seed=seed, packet_loss_pct=10.0) for seed in (7, 7, 8)]
    a, b, c = (r.truth_pos_ned_m for r in runs)
    assert all(r.ok for r in runs), [r.mission for r in runs]
    assert np.array_equal(a, b) and np.array_equal(runs[0].truth_t_s, runs[1].truth_t_s)
    assert [e.text for e in runs[0].events] == [e.text for e in runs[1].events]
    assert a.shape != c.shape or not np.array_equal(a, c)  # the loss pattern differs


def test_physics_at_50_hz_flies_as_at_100_hz() -> None:
    """Without estimate errors (their random draws depend on the physics rate): the same flight either way."""
    demo = mission("demo.yaml")
    r50, r100 = (run_lockstep(demo, seed=1, physics_hz=hz, response="fast") for hz in (50.0, 100.0))
    assert r50.ok and r100.ok
    assert abs(r50.min_separation_m - r100.min_separation_m) < 0.05
    assert abs(r50.min_obstacle_clearance_m - r100.min_obstacle_clearance_m) < 0.05
    assert abs(r50.max_formation_error_m - r100.max_formation_error_m) < 0.1


def test_a_leader_whose_link_drops_makes_everyone_hold() -> None:
    """As tests/flight/test_faults.py: one second into the goto the leader's link goes down both ways."""
    survey = mission("survey-line.yaml")
    drop = LockstepFault(1, "link_down", step="goto", after_s=1.0)
    result = run_lockstep(survey, seed=1, faults=[drop], settle_after_s=6.0)
    assert not result.ok and result.mission.state == "failed" and "leader lost" in result.mission.reason
    assert any("vehicle 1 stale" in t and "all vehicles hold" in t for t in failsafes(result)), failsafes(result)
    end = result.final_truth
    assert all(t.mode == HOLD and speed(t) < 0.3 and not t.landed for t in end), end


def test_a_follower_whose_link_drops_is_left_behind_and_held_when_it_returns() -> None:
    survey = mission("survey-line.yaml")
    faults = [LockstepFault(4, "link_down", step="goto", after_s=1.0),
              LockstepFault(4, "link_up", step="goto", after_s=6.0)]  # fmt: skip
    result = run_lockstep(survey, seed=1, faults=faults)
    texts = failsafes(result)
    assert any("vehicle 4 stale" in t and "dropped from the formation and held, the others go on" in t
               for t in texts), texts  # fmt: skip
    assert any("vehicle 4 link back: commanded to hold" in t for t in texts), texts
    assert result.mission.state == "incomplete" and "vehicle 4 stale" in result.mission.reason, result.mission
    end = result.final_truth
    assert all(t.pos_ned_m[0] < 3.0 and t.pos_ned_m[1] > 3.0 for t in end[:3])  # the three flew the whole survey
    assert result.landed_disarmed


def test_a_refused_arm_aborts_cleanly_with_the_vehicles_reason() -> None:
    survey = mission("survey-line.yaml")
    refuse = LockstepFault(3, "refuse_arming", {"reason": "accelerometer not calibrated"})
    result = run_lockstep(survey, seed=1, faults=[refuse])
    reason = result.mission.reason
    assert result.mission.state == "failed" and "vehicle 3" in reason and "Arming denied" in reason, reason
    assert "accelerometer not calibrated" in reason
    assert all(t.landed and not t.armed for t in result.final_truth), result.final_truth


def test_the_station_can_be_driven_step_by_step() -> None:
    """Lockstep as a context manager: the caller drives the station, the emulator is at hand."""
    survey = mission("survey-line.yaml")

    async def main() -> tuple[list[str], float, str | None]:
        async with Lockstep(survey, seed=3) as ls:
            await ls.station.connect()
            await ls.station.arm()
            armed = [t.mode for t in ls.truth() if t.armed]
            await ls.station.takeoff()
            return armed, min(t.altitude_m for t in ls.truth()), ls.station.check("takeoff")

    armed, altitude, again = run_virtual(main())
    assert len(armed) == 4
    assert altitude > survey.altitude_m - 0.6
    assert again is not None and "already in air" in again and "groundstation land|hold|rtl MISSION" in again


# -- command line and Monte Carlo -----------------------------------------------------------------------------

def test_simulate_with_vehicles_prints_the_truth_figures_as_json() -> None:
    done = subprocess.run([sys.executable, "-m", "groundstation", "simulate", "missions/survey-line.yaml",
                           "--vehicles", "fast", "--seed", "2", "--json"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["ok"] and summary["vehicles"] == "fast" and summary["landed_disarmed"]
    assert summary["truth_min_separation_m"] >= 1.5 and summary["speedup"] > 1.0


def _bench():
    spec = importlib.util.spec_from_file_location("monte_carlo", ROOT / "bench" / "monte_carlo.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_short_seeded_monte_carlo_runs_and_repeats() -> None:
    bench = _bench()
    figures, rows = bench.run(5, seed=5, loss_pct=10.0, workers=1, response="fast", changes=1)
    assert figures["trials"] == 5 and 0.0 <= figures["success_rate"] <= 1.0
    assert {"separation_breaches", "obstacle_collisions", "min_separation_p50_m", "min_separation_p1_m",
            "settled_moving_p95_m_median", "wall_s_per_trial"} <= figures.keys()
    for row in rows:
        m, layout = bench.random_mission(np.random.default_rng([5, row["trial"]]), changes=1)
        points = np.array(layout)
        gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)[np.triu_indices(4, 1)]
        assert gaps.min() >= 2.0 and np.all((points >= 0) & (points <= 20))
        assert m.sim.start_offsets_ne_m == layout and np.allclose(m.start_center_ne_m, points.mean(axis=0))
        assert len(m.obstacles) == 1 and sum(s.kind == "formation" for s in m.steps) == 2
        assert all(0.25 <= lag <= 1.5 for lag in row["lags_s"])
    shortest = min(rows, key=lambda r: r["simulated_s"])
    again = bench.run_trial(shortest["trial"], 5, 10.0, "fast", changes=1)
    assert again["min_separation_m"] == shortest["min_separation_m"] and again["reason"] == shortest["reason"]


def test_the_lag_knob_is_calibrated_on_the_px4_response() -> None:
    bench = _bench()
    table = bench.lag_table("px4")
    assert table is not None
    gains, lags = zip(*table, strict=True)
    assert all(a >= b for a, b in itertools.pairwise(lags))  # a stiffer velocity loop responds sooner
    assert lags[0] > 1.5 and lags[-1] < 0.5  # the gains span the drawn 0.25-1.5 s (clipped below ~0.3 s)
    plan = bench.response_plan(np.random.default_rng(0), 4, "px4", table)
    assert plan["response"] == "px4" and set(plan["vehicle_params"]) == {1, 2, 3, 4}
    assert all(min(gains) <= p[bench.LAG_KNOB] <= max(gains) for p in plan["vehicle_params"].values())


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_a_follower_with_downlink_loss_only_is_held_and_avoided(seed: int) -> None:
    """Issue 9, case 3: vehicle 4's telemetry stops but it still hears the station (downlink-only loss) in the
    middle of the line's slide along itself: it is dropped and held (not left on MAVSDK's resent setpoint), and the
    others keep the minimum separation from it (truth)."""
    survey = mission("survey-line.yaml")
    steps = [*survey.steps[:2], HoldStep(duration_s=1.0), GotoStep(waypoints_ne_m=[(0.0, 2.5)], speed_mps=3.0),
             LandStep()]  # fmt: skip
    limits = survey.limits.model_copy(update={"settle_timeout_s": 3.0})
    deaf = LockstepFault(4, "packet_loss", {"down_pct": 100}, step="goto", after_s=0.5)
    result = run_lockstep(survey.model_copy(update={"steps": steps, "limits": limits}), seed=seed, faults=[deaf])
    texts = failsafes(result)
    assert any("vehicle 4 stale" in t and "dropped from the formation and held" in t for t in texts), texts
    assert result.min_separation_m >= survey.limits.min_separation_m, result.min_separation_m
    assert not result.ok and "vehicle 4" in result.mission.reason, result.mission


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_latency_switched_on_in_formation_flight_makes_all_hold(seed: int) -> None:
    """Issue 9, case 4 in flight: 300 ms latency with 100 ms jitter on every link from 1 s into the first goto
    (the station measured fast links before the formation flew). The in-flight probes see a leader's link beyond
    what the safety prediction allows: all hold, the mission fails (not "done"), and the truth separation held."""
    demo = mission("demo.yaml")
    slow = LockstepFault(0, "latency", {"latency_ms": 300, "jitter_ms": 100}, step="goto", after_s=1.0)
    result = run_lockstep(demo, seed=seed, faults=[slow])
    texts = failsafes(result)
    assert any("link delay" in t and "leader, all vehicles hold" in t for t in texts), texts
    assert result.mission.state == "failed" and "link delay" in result.mission.reason, result.mission
    assert result.min_separation_m >= demo.limits.min_separation_m, result.min_separation_m


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_follower_whose_link_turns_slow_in_flight_is_held_and_avoided(seed: int) -> None:
    """The same latency on follower 4's link only, switched on while the line hovers: 4 is dropped and held (its
    setpoints would be late), then the line slides along itself towards 4: nobody comes closer to it than the
    minimum (truth), and the result says so."""
    survey = mission("survey-line.yaml")
    steps = [*survey.steps[:2], HoldStep(duration_s=10.0), GotoStep(waypoints_ne_m=[(0.0, 2.5)], speed_mps=3.0),
             HoldStep(duration_s=1.0), LandStep()]  # fmt: skip
    limits = survey.limits.model_copy(update={"settle_timeout_s": 3.0})
    slow = LockstepFault(4, "latency", {"latency_ms": 300, "jitter_ms": 100}, step="hold", after_s=0.5)
    result = run_lockstep(survey.model_copy(update={"steps": steps, "limits": limits}), seed=seed, faults=[slow])
    texts = failsafes(result)
    assert any("vehicle 4 link delay" in t and "dropped from the formation and held" in t for t in texts), texts
    assert not any(f"vehicle {i} link delay" in t for i in (1, 2, 3) for t in texts), texts
    assert result.min_separation_m >= survey.limits.min_separation_m, result.min_separation_m
    assert result.mission.state == "incomplete" and "vehicle 4 link delay" in result.mission.reason, result.mission
    assert result.landed_disarmed, result.final_truth


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_follower_held_in_the_middle_of_a_9_vehicle_square_is_avoided(seed: int) -> None:
    """Issue 9, case 1 (vehicles passed a held one at 0.105 m in a 9-vehicle square): the centre follower's link
    goes down both ways 2 s into the square's flight north; PX4 holds it (offboard loss) where it is, and the
    south row flies on through where it hovers, there and back. Nobody comes closer than the minimum (truth), and
    the result is not "done"."""
    square = mission("square-9.yaml")
    drop = LockstepFault(7, "link_down", step="goto", after_s=2.0)
    result = run_lockstep(square, seed=seed, faults=[drop], settle_after_s=10.0)
    texts = failsafes(result)
    assert any("vehicle 7 stale" in t and "dropped from the formation and held" in t for t in texts), texts
    assert result.min_separation_m >= square.limits.min_separation_m, result.min_separation_m
    assert not result.ok and "vehicle 7" in result.mission.reason, result.mission
    held = result.final_truth[6]
    assert held.mode == HOLD and not held.landed, held  # it never heard the land: still hovering, named
    assert all(t.landed for k, t in enumerate(result.final_truth) if k != 6), result.final_truth


def test_neighbours_closer_than_the_landing_clearance_land_one_after_the_other(tmp_path: Path) -> None:
    """PX4's AUTO.LAND is not under the safety filter: a square of 4.8 m sides (< min_separation_m +
    estimate_margin_m + 2 land_drift_m = 5.5 m, diagonals 6.8 m) lands a diagonal first; the others fly the
    formation meanwhile and land once it is on the ground (in one more wave or two, by their land points then); by
    truth no pair comes under the minimum separation while landing."""
    text = (MISSIONS / "demo.yaml").read_text()
    text = text[:text.index("steps:")] + ("steps:\n  - takeoff\n  - formation: {shape: square, "
                                          "spacing_m: 4.8}\n  - hold: 2\n  - land\n")  # fmt: skip
    path = tmp_path / "square.yaml"
    path.write_text(text)
    square = load_mission(path)
    result = run_lockstep(square, seed=3, response="px4")
    assert result.ok and result.landed_disarmed, result.mission
    texts = [e.text for e in result.events]
    plan = next(t for t in texts if t.startswith("landing in"))
    assert plan.startswith("landing in 2 waves") and "closer than 5.5 m" in plan, plan
    lands = [k for k, t in enumerate(texts) if t.startswith("land: ")]
    wave = texts[lands[0]].removeprefix("land: vehicles ").removesuffix(" ok")
    assert wave in ("1, 4", "2, 3")  # a diagonal (the start layout is the square: 1-4 and 2-3 are its diagonals)
    assert lands[0] < texts.index(f"landed: vehicles {wave} ok") < lands[1]
    assert texts[lands[-1]] == "land: all vehicles ok"
    assert square.limits.min_separation_m <= result.min_landing_separation_m < math.inf
    assert result.min_separation_m >= square.limits.min_separation_m


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6, 7, 8])
def test_the_corridor_lands_in_waves_with_the_waiting_vehicles_holding_their_slots(seed: int) -> None:
    """The corridor's 5 m square ends 5.5 m from its fence and lands a diagonal first. Meanwhile the waiting
    pair flies the formation next to the landing pair's bodies, 4.6 m of which the safety filter keeps clear: by
    truth they give way by less than 1.5 m (1.1-1.3 m seen; pushed at the recovery speed of 4 m/s, they were
    thrown toward the fence, which ended the mission early in 4 seeds of 8) and everyone lands."""
    corridor = mission("geofence-corridor.yaml")
    result = run_lockstep(corridor, seed=seed, response="px4")
    assert result.ok and result.landed_disarmed, result.mission
    texts = [e.text for e in result.events]
    first = next(e for e in result.events if e.text.startswith("land: vehicles "))
    wave = [int(i) for i in first.text.removeprefix("land: vehicles ").removesuffix(" ok").split(", ")]
    done = next(e for e in result.events if e.text == f"landed: {first.text.removeprefix('land: ')}")
    assert texts.index(first.text) < texts.index(done.text) < texts.index("land: all vehicles ok")
    during = (result.truth_t_s >= first.time_s) & (result.truth_t_s <= done.time_s)
    waiting = [k for k in range(4) if k + 1 not in wave]
    start = result.truth_pos_ned_m[np.argmax(during), waiting, :2]
    moved = np.linalg.norm(result.truth_pos_ned_m[during][:, waiting, :2] - start, axis=-1).max()
    assert moved < 1.5, f"a waiting vehicle strayed {moved:.2f} m while vehicles {wave} landed"
    assert result.min_separation_m >= corridor.limits.min_separation_m
