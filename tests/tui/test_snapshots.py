"""Screenshot baselines of the main screen at the smallest supported size (100 x 30), from fixed snapshots.

Update with ``pytest tests/tui --snapshot-update`` only after looking at the diff (snapshot_report.html).
"""

from __future__ import annotations

from groundstation.engine.state import StationSnapshot
from groundstation.tui import GroundStationApp, SnapshotView

SIZE = (100, 30)


def test_not_connected_screen(snap_compare, not_connected: StationSnapshot) -> None:
    assert snap_compare(GroundStationApp(SnapshotView(not_connected)), terminal_size=SIZE)


def test_formation_flight_screen(snap_compare, in_formation: StationSnapshot) -> None:
    """Fleet rows (stale and lost coloured), map with slots, path, obstacle and fence, log, status bar."""
    assert snap_compare(GroundStationApp(SnapshotView(in_formation)), terminal_size=SIZE)


def test_help_screen(snap_compare, not_connected: StationSnapshot) -> None:
    assert snap_compare(
        GroundStationApp(SnapshotView(not_connected)), press=["question_mark"], terminal_size=SIZE
    )
