"""Take-off layers: vehicles too close for one take-off altitude go up to different ones, and a start the layers
cannot make safe (closer than the minimum separation, or layers above the ceiling) is refused with the reason."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from groundstation.core.limits import pairwise_distances
from groundstation.errors import MissionErrors
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission, parse_mission, summary_line
from groundstation.mission.plan import start_problem, takeoff_clearance_m, takeoff_layer_m, takeoff_layers

DEMO_PATH = Path(__file__).parents[2] / "missions" / "demo.yaml"
PLAN = flight_plan(load_mission(DEMO_PATH))
LIMITS = PLAN.limits


@pytest.mark.parametrize("layout", [
    [(0.0, 3.0 * i) for i in range(4)],  # a row 3 m apart
    [(0.0, 0.0), (0.0, 2.0), (2.0, 0.0), (2.0, 2.0)],  # a 2 m square: everyone too close to everyone
    [(0.0, 0.0), (0.0, 4.5), (0.0, 9.0), (2.0, 2.0)],  # one vehicle between two clear ones
])  # fmt: skip
def test_vehicles_closer_than_the_clearance_take_off_in_different_layers(layout) -> None:
    pos = np.array(layout)
    layers = takeoff_layers(pos, LIMITS)
    close = pairwise_distances(pos) < takeoff_clearance_m(LIMITS)
    np.fill_diagonal(close, False)
    assert not (close & (layers[:, None] == layers[None, :])).any(), layers
    assert set(layers.tolist()) == set(range(layers.max() + 1))  # no empty layer: no needless height


def test_a_row_at_the_clearance_is_one_layer_and_a_3_m_row_two() -> None:
    assert takeoff_layers(np.array([(0.0, 4.0 * i) for i in range(4)]), LIMITS).tolist() == [0, 0, 0, 0]
    assert takeoff_layers(np.array([(0.0, 3.0 * i) for i in range(4)]), LIMITS).tolist() == [0, 1, 0, 1]
    # measured positions at rest scatter: a row laid out at the clearance stays one layer within the tolerance
    assert takeoff_layers(np.array([(0.0, 3.9 * i) for i in range(4)]), LIMITS, 0.2).tolist() == [0, 0, 0, 0]
    assert takeoff_layer_m(LIMITS) >= LIMITS.min_separation_m + 2.0


def test_the_starts_the_layers_cannot_make_safe_are_refused_with_the_reason() -> None:
    obstacles = PLAN.obstacles_ne()
    assert start_problem(PLAN, np.array([(0.0, 3.0 * i) for i in range(4)]), obstacles) is None
    problem = start_problem(PLAN, np.array([(0.0, 0.0), (0.0, 1.0), (20.0, 0.0), (20.0, 8.0)]), obstacles)
    assert problem is not None and "vehicles 1 and 2 start 1.00 m apart" in problem and "min_separation_m" in problem
    low = replace(PLAN, limits=replace(LIMITS, max_altitude_m=10.0))
    square = np.array([(0.0, 0.0), (0.0, 2.0), (2.0, 0.0), (2.0, 2.0)])  # 4 layers: up to 5 + 3 x 5 = 20 m
    problem = start_problem(low, square, obstacles)
    top_m = PLAN.altitude_m + 3 * takeoff_layer_m(LIMITS)
    assert problem is not None and "4 layers" in problem and f"{top_m:g} m" in problem and "max_altitude_m" in problem


def _row(spacing_m: float):
    """The demo's first formation from the emulator's row ``spacing_m`` apart, validated and checked."""
    data = yaml.safe_load(DEMO_PATH.read_text(encoding="utf-8"))
    data["sim"] = {"start_spacing_m": spacing_m}
    data["steps"] = ["takeoff", {"formation": "square"}, "land"]
    return parse_mission(yaml.safe_dump(data))


def test_check_accepts_a_start_the_layers_keep_apart_and_says_how_they_take_off() -> None:
    """The assembly from a row 2.2 m apart is not a slot conflict for vehicles in different layers (they are apart
    in altitude until horizontally clear); the summary tells the mission's writer who goes higher."""
    assert f"take off higher, first (vehicles 2 and 4 +{takeoff_layer_m(LIMITS):g} m)" in summary_line(_row(2.2))
    assert "take off higher" not in summary_line(_row(5.0))
    with pytest.raises(MissionErrors, match="closer than limits.min_separation_m"):
        _row(1.2)
