"""Every mission shipped in missions/ passes the checks, and its documented forms load as written."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.engine.state import Role
from groundstation.errors import MissionErrors
from groundstation.mission.loader import load_mission, parse_mission, summary_line
from groundstation.mission.schema import FormationStep, GotoStep, HoldStep, TakeoffStep

MISSIONS = sorted((Path(__file__).parents[2] / "missions").glob("*.yaml"))


def test_missions_exist() -> None:
    assert {"paper-6uav", "local-minimum-single", "local-minimum-double"} <= {p.stem for p in MISSIONS}


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_shipped_mission_checks_ok(path: Path) -> None:
    mission = load_mission(path)
    assert mission.steps and len(mission.leader_indices) >= 3


def test_step_spellings_and_connection_forms() -> None:
    mission = parse_mission(
        """
name: forms
fleet:
  - {system_id: 1, connection: "udpin:127.0.0.1:14540", role: leader}
  - {system_id: 2, connection: "udpin://127.0.0.1:14541", role: leader}
  - {system_id: 3, connection: "udp://:14542", role: leader}
  - {system_id: 4, connection: "udpin://127.0.0.1:14543"}
steps:
  - takeoff: 12
  - formation: square
  - {formation: {shape: line, spacing_m: 6, heading_deg: 90, transition_s: 8, wait: false}}
  - goto: {waypoints_ne_m: [[10, 0]], speed_mps: 2}
  - hold: 5
  - rtl
"""
    )
    assert [v.connection for v in mission.fleet][:3] == [
        "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541", "udpin://0.0.0.0:14542"]
    assert mission.fleet[3].role is Role.FOLLOWER
    takeoff, square, line, goto, hold, rtl = mission.steps
    assert isinstance(takeoff, TakeoffStep) and takeoff.altitude_m == 12
    assert isinstance(square, FormationStep) and square.shape == "square" and square.wait
    assert isinstance(line, FormationStep) and (line.spacing_m, line.heading_deg, line.wait) == (6, 90, False)
    assert isinstance(goto, GotoStep) and goto.speed_mps == 2
    assert isinstance(hold, HoldStep) and hold.duration_s == 5
    assert rtl.kind == "rtl"


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_a_mission_is_flown_unless_offline_only_and_check_says_which(path: Path) -> None:
    """``fly``, ``tui`` and ``simulate --vehicles`` load with ``flight=True``: the paper's scenarios (faster than
    PX4 flies, vehicles 4 m apart at a 50-m minimum separation) are refused there, naming the key."""
    mission = load_mission(path)
    if not mission.offline_only:
        assert load_mission(path, flight=True) == mission
        assert "offline only" not in summary_line(mission)
        return
    assert "offline only" in summary_line(mission)
    with pytest.raises(MissionErrors) as caught:
        load_mission(path, flight=True)
    assert [e.field for e in caught.value.errors] == ["offline_only"]
    assert str(caught.value).startswith(f"{path}:")
