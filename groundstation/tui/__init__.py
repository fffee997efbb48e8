"""Textual operator TUI: widgets render :class:`~groundstation.engine.state.StationSnapshot`; commands go to the engine."""

from groundstation.tui.app import GroundStationApp
from groundstation.tui.commands import SnapshotView, StationView

__all__ = ["GroundStationApp", "SnapshotView", "StationView"]
