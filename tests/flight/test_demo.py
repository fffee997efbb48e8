"""missions/demo.yaml flown to the end through the real MAVSDK client against sim_stub, judged on truth."""

from __future__ import annotations

import numpy as np

from tests.flight.harness import Flight, Sample, mission

SETTLE_S = 3.0  # after a switch's transition ends, the formation error must be under the bound
FORMATION_ERROR_BOUND_M = 2.5  # truth vs slot; includes lag behind the gotos' velocity steps (2 m/s)


def settled_errors(samples: list[Sample], transition_s: float) -> dict[str, float]:
    """Largest truth formation error per formation step, from its transition's end + SETTLE_S until the next
    formation step starts or the formation flight ends (the first formation has no transition)."""
    starts = [
        (s.wall_s, s.snap.mission_step)
        for k, s in enumerate(samples)
        if "formation" in s.snap.mission_step and samples[k - 1].snap.mission_step != s.snap.mission_step
    ]
    out = {}
    for k, (t0, step) in enumerate(starts):
        t_from = t0 + (transition_s if k else 0.0) + SETTLE_S
        t_to = starts[k + 1][0] if k + 1 < len(starts) else np.inf
        errs = [e for s in samples if t_from <= s.wall_s < t_to and (e := s.formation_error_m()) is not None]
        out[step] = max(errs) if errs else np.nan
    return out


async def test_demo_flies_to_the_end_safely_and_keeps_formation(tmp_path) -> None:
    demo = mission("demo.yaml")
    async with Flight(demo, log_path=tmp_path / "demo.jsonl") as flight:
        await flight.station.run_mission()
        result = await flight.station.wait_mission()
        end = flight.truth()
    assert result.ok, result
    assert result.steps_done == len(demo.steps)
    assert flight.min_pair_distance_m() >= demo.limits.min_separation_m
    assert flight.min_obstacle_clearance_m() > 0.0
    errors = settled_errors(flight.samples, demo.limits.transition_s)
    assert len(errors) == 3, errors  # square, triangle, line
    assert all(e < FORMATION_ERROR_BOUND_M for e in errors.values()), errors
    assert all(t.landed and not t.armed for t in end), end
    assert (tmp_path / "demo.jsonl").stat().st_size > 0
