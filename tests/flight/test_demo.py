"""missions/demo.yaml flown to the end through the real MAVSDK client against sim_stub, judged on truth."""

from __future__ import annotations

import numpy as np

from tests.flight.harness import Flight, Sample, mission

# settled formation error p95, truth vs slots (samples the station reports settled: mission running, settled after
# its last change, nothing being avoided). The truth figure includes PX4's position-estimate error (0.15-0.2 m RMS
# per axis per vehicle in the SITL data: the max over 4 vehicles has a p95 of 0.52 m however well the station
# flies, bench/error_budget.py); the station's own figure (its estimates vs slots) is what the control law is
# responsible for.
TRUTH_P95_M = 1.5  # as tests/sim/test_px4_formation.py
BELIEVED_MOVING_P95_M = 0.9
BELIEVED_HOVER_P95_M = 0.9


def settled_p95(samples: list[Sample], moving: bool, believed: bool = False) -> float:
    """p95 of the formation error over the settled samples with the reference moving (>= 1.9 m/s) or at rest."""
    errs = [e for s in samples if s.snap.formation_settled and (s.snap.reference_speed_mps >= 1.9) == moving
            and (moving or s.snap.reference_speed_mps < 0.01)
            and (e := (s.snap.formation_error_m if believed else s.formation_error_m())) is not None]
    assert errs, "no settled samples"
    return float(np.percentile(errs, 95))


async def test_demo_flies_to_the_end_safely_and_keeps_formation(tmp_path) -> None:
    demo = mission("demo.yaml")
    async with Flight(demo, log_path=tmp_path / "demo.jsonl") as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        end = await flight.truth()
    assert result.ok, result
    assert result.steps_done == len(demo.steps)
    assert flight.min_pair_distance_m() >= demo.limits.min_separation_m
    assert flight.min_obstacle_clearance_m() > 0.0
    figures = {(moving, believed): settled_p95(flight.samples, moving, believed)
               for moving in (True, False) for believed in (True, False)}
    assert figures[True, True] <= BELIEVED_MOVING_P95_M and figures[False, True] <= BELIEVED_HOVER_P95_M, figures
    assert figures[True, False] <= TRUTH_P95_M and figures[False, False] <= TRUTH_P95_M, figures
    assert all(t.landed and not t.armed for t in end), end
    assert (tmp_path / "demo.jsonl").stat().st_size > 0
