"""``groundstation plot LOG``: a flight log drawn to PNGs with the same plots as the offline simulator.

Trajectories top-down (east across, north up) with obstacles and the geofence, the smallest distance between two
vehicles over time, each vehicle's speed and distance to the first; written by :func:`groundstation.plots.save_plots`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.core import Obstacles
from groundstation.engine.flightlog import read_flight_log
from groundstation.plots import save_plots


def plot_flight_log(log_path: Path, out_dir: Path) -> list[Path]:
    """Write the PNGs of the log at ``log_path`` into ``out_dir``; GroundStationError if it is not a flight log."""
    flight = read_flight_log(log_path)
    header = flight.header
    obstacles = Obstacles.from_cylinders([]) if not header.get("obstacles") else Obstacles(
        *(np.array(col, dtype=float) for col in _columns(header["obstacles"]))
    )  # fmt: skip
    fence = np.array(header.get("geofence_ned_m") or [], dtype=float).reshape(-1, 2)
    return save_plots(
        Path(out_dir),
        flight.t_s - (flight.t_s[0] if flight.t_s.size else 0.0),
        flight.pos_ned_m[..., :2],
        flight.vel_ned_mps[..., :2],
        [f"vehicle {sid}" for sid in flight.ids],
        obstacles=obstacles,
        geofence_ne_m=fence if len(fence) else None,
        geofence_radius_m=header.get("geofence_radius_m"),
        title=f"flight log {Path(log_path).name}: {header.get('mission', '')}",
    )


def _columns(rows: list[list[float]]) -> tuple[list[list[float]], list[float], list[float]]:
    """[north, east, collision, influence] rows -> (centres (m, 2), collision (m,), influence (m,))."""
    return [r[:2] for r in rows], [r[2] for r in rows], [r[3] for r in rows]
