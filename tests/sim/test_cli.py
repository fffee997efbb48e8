"""The command line, run as a user runs it (``python -m groundstation``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "groundstation", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=False)


def test_simulate_json_is_one_object_with_the_metrics(tmp_path: Path) -> None:
    done = _cli("simulate", "missions/local-minimum-single.yaml", "--json", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert {"min_separation_m", "min_obstacle_distance_m", "final_distance_from_1_m", "time_to_target_s",
            "follower_speed_mps", "collisions"} <= summary.keys()
    assert summary["collisions"] == 0 and summary["time_to_target_s"] is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "distances.png", "separation.png", "speeds.png", "states.csv", "trajectories.png"]
    header = (tmp_path / "states.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header.startswith("t_s,1_north_m,1_east_m")


def test_simulate_without_rotation_reports_the_stall(tmp_path: Path) -> None:
    done = _cli("simulate", "missions/local-minimum-double.yaml", "--no-rotation", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert "rotational force off" in done.stdout and "NOT reached" in done.stdout


def test_check_ok_prints_a_summary() -> None:
    done = _cli("check", "missions/paper-6uav.yaml")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("OK missions/paper-6uav.yaml: 'paper-6uav': 6 vehicles (3 leaders)")


def test_check_bad_file_exits_2_with_one_line_per_error_and_no_traceback() -> None:
    done = _cli("check", "tests/mission/bad/negative_speed.yaml")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.splitlines() == [
        "tests/mission/bad/negative_speed.yaml:12: steps[2].goto.speed_mps: invalid value -3 (expected a number > 0)"]


def test_simulate_bad_file_exits_2_without_traceback(tmp_path: Path) -> None:
    done = _cli("simulate", "tests/mission/bad/path_through_obstacle.yaml", "--out", str(tmp_path))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "collision radius" in done.stderr and done.stdout == ""
