"""Fleet table: one row per vehicle, rendered from :class:`~groundstation.engine.state.VehicleSnapshot`.

The highlighted row is the "selected vehicle" that the per-vehicle commands target.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.widgets import DataTable

from groundstation.engine.state import LinkStatus, StationSnapshot, VehicleSnapshot

LINK_STYLE = {
    LinkStatus.OK: "green",
    LinkStatus.STALE: "bold yellow",
    LinkStatus.LOST: "bold white on red",
    LinkStatus.NOT_CONNECTED: "dim",
}
SHORT_MODE = {"RETURN_TO_LAUNCH": "RTL", "POSCTL": "POSCTL", "UNKNOWN": "?"}
SHORT_LANDED = {
    "ON_GROUND": "ground",
    "TAKING_OFF": "takeoff",
    "IN_AIR": "air",
    "LANDING": "landing",
    "UNKNOWN": "?",
}

COLUMNS = (  # (key, header, width in cells): fixed, so that updates never re-lay the screen out
    ("id", "ID", 3),
    ("role", "Role", 8),
    ("link", "Link", 10),
    ("mode", "Mode", 9),
    ("armed", "Armed", 5),
    ("landed", "Landed", 7),
    ("battery", "Batt", 4),
    ("gps", "GPS", 6),
    ("alt", "Alt m", 5),
    ("speed", "GS m/s", 6),
    ("slot", "Slot m", 6),
    ("lag", "Lag s", 5),
    ("health", "Health / status", 25),
)


def _num(value: float | None, fmt: str = ".1f") -> Text:
    return Text("-" if value is None else format(value, fmt), justify="right")


def _link(v: VehicleSnapshot) -> Text:
    if v.link is LinkStatus.NOT_CONNECTED:
        return Text("-", style=LINK_STYLE[v.link])
    age = "" if math.isinf(v.link_age_s) else f" {v.link_age_s:.1f}s"
    return Text(f"{v.link.value}{age}", style=LINK_STYLE[v.link])


def vehicle_cells(v: VehicleSnapshot) -> dict[str, Text | str]:
    """The table cells of one vehicle, keyed by column key."""
    speed = None if v.vel_ned_mps is None else math.hypot(v.vel_ned_mps[0], v.vel_ned_mps[1])
    health = v.health_detail or ("ok" if v.health_ok else "")
    if v.last_status_text:
        health = f"{health} | {v.last_status_text}" if health else v.last_status_text
    return {
        "id": Text(str(v.system_id), style="bold"),
        "role": v.role.value,
        "link": _link(v),
        "mode": SHORT_MODE.get(v.flight_mode, v.flight_mode),
        "armed": Text("ARMED", style="bold red") if v.armed else Text("no", style="dim"),
        "landed": SHORT_LANDED.get(v.landed_state, v.landed_state),
        "battery": _num(v.battery_pct, ".0f"),
        "gps": f"{v.gps_fix.replace('FIX_', '').replace('_', ' ')} {v.gps_satellites}",
        "alt": _num(v.altitude_m),
        "speed": _num(speed),
        "slot": _num(v.slot_error_m),
        "lag": _num(v.response_lag_s),
        "health": Text(health, style="green" if v.health_ok and not v.health_detail else "yellow"),
    }


class FleetTable(DataTable):
    """The fleet as a row-cursor table; call :meth:`show` with each new snapshot."""

    DEFAULT_CSS = """
    FleetTable { height: auto; max-height: 12; scrollbar-size-horizontal: 0; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id, cursor_type="row", zebra_stripes=False)
        self._ids: tuple[int, ...] = ()
        self._cells: dict[int, dict[str, Text | str]] = {}

    def on_mount(self) -> None:
        for key, label, width in COLUMNS:
            self.add_column(label, key=key, width=width)

    def show(self, snap: StationSnapshot) -> None:
        ids = tuple(v.system_id for v in snap.vehicles)
        if ids != self._ids:
            cursor = self.cursor_row
            self.clear()
            for v in snap.vehicles:
                cells = self._cells[v.system_id] = vehicle_cells(v)
                self.add_row(*(cells[key] for key, _, _ in COLUMNS), key=str(v.system_id))
            self._ids = ids
            self.move_cursor(row=min(cursor, max(len(ids) - 1, 0)))
            return
        for v in snap.vehicles:
            old, new = self._cells[v.system_id], vehicle_cells(v)
            for key, value in new.items():
                if value != old[key]:
                    self.update_cell(str(v.system_id), key, value)
            self._cells[v.system_id] = new

    @property
    def selected_id(self) -> int | None:
        """System id of the highlighted row, None when the table is empty."""
        if not self._ids or not 0 <= self.cursor_row < len(self._ids):
            return None
        return self._ids[self.cursor_row]
