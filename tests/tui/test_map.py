"""The map puts things where an operator expects them: north up, east right, everything in view."""

from __future__ import annotations

from collections.abc import Callable

from groundstation.engine.state import Obstacle, Role, StationSnapshot, VehicleSnapshot
from groundstation.tui.map import draw_map


def _where(text: str, char: str) -> tuple[int, int]:
    for row, line in enumerate(text.splitlines()):
        if char in line:
            return row, line.index(char)
    raise AssertionError(f"{char!r} not on the map:\n{text}")


def test_north_is_up_east_is_right_and_far_obstacles_fit(
    make_snapshot: Callable[..., StationSnapshot],
) -> None:
    vehicles = (
        VehicleSnapshot(system_id=1, role=Role.LEADER, slot=0, pos_ned_m=(40.0, 0.0, -5.0)),
        VehicleSnapshot(system_id=2, role=Role.FOLLOWER, slot=1, pos_ned_m=(0.0, 40.0, -5.0)),
    )
    snap = make_snapshot(vehicles, formation="line", obstacles=(Obstacle(-200.0, 0.0, 5.0, 10.0),))
    canvas, metres_per_col = draw_map(snap, 40, 16)
    lines = ["".join(chars for chars, _ in runs) for runs in canvas.runs()]
    text = "\n".join(lines)
    (row1, col1), (row2, col2) = _where(text, "1"), _where(text, "2")
    assert row1 < row2 and col2 > col1
    assert 5.0 < metres_per_col < 40.0  # zoomed out far enough for the obstacle 200 m south
    assert any("\u2800" < ch <= "\u28ff" for ch in lines[-2])  # obstacle drawn near the bottom
