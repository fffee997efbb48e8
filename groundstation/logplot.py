"""``groundstation plot LOG``: a flight log drawn to PNG (matplotlib, headless Agg backend).

Three panels: trajectories top-down (east right, north up) with obstacles and the geofence; the smallest
distance between two vehicles over time against the mission's minimum separation; each vehicle's speed.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from groundstation.flightlog import FlightLog, read_flight_log  # noqa: E402


def plot_flight_log(log_path: Path, png_path: Path) -> Path:
    """Draw the log at ``log_path`` to ``png_path``; GroundStationError if it is not a flight log."""
    flight = read_flight_log(log_path)
    fig, (top, sep, speed) = plt.subplots(1, 3, figsize=(16, 5.2), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    fig.suptitle(f"flight log: {flight.header.get('mission', '?')} ({Path(log_path).name})")
    _top_down(top, flight)
    _separation(sep, flight)
    _speeds(speed, flight)
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return png_path


def _top_down(ax: plt.Axes, flight: FlightLog) -> None:
    for north, east, collision, influence in flight.header.get("obstacles", []):
        ax.add_patch(Circle((east, north), collision, color="tab:red", alpha=0.5))
        ax.add_patch(Circle((east, north), influence, fill=False, ls="--", color="tab:red", alpha=0.6))
    fence = flight.header.get("geofence_ned_m") or []
    if fence:
        ax.add_patch(Polygon([(e, n) for n, e in fence], closed=True, fill=False, color="k", lw=1.5))
    radius = flight.header.get("geofence_radius_m")
    if radius:
        ax.add_patch(Circle((0.0, 0.0), radius, fill=False, color="k", lw=1.5))
    for k, sid in enumerate(flight.ids):
        ne = flight.pos_ned_m[:, k, :2]
        ok = np.isfinite(ne).all(axis=1)
        if ok.any():
            line = ax.plot(ne[ok, 1], ne[ok, 0], lw=1.2, label=f"vehicle {sid}")[0]
            ax.plot(ne[ok, 1][-1], ne[ok, 0][-1], "o", color=line.get_color())
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("trajectories (top-down, common NED frame)")


def _separation(ax: plt.Axes, flight: FlightLog) -> None:
    t = flight.t_s - (flight.t_s[0] if flight.t_s.size else 0.0)
    ax.plot(t, flight.min_separation_m, color="tab:blue", label="min distance between two vehicles")
    limit = flight.header.get("min_separation_m")
    if limit:
        ax.axhline(limit, color="tab:red", ls="--", label=f"minimum separation {limit:g} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("metres")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("separation")


def _speeds(ax: plt.Axes, flight: FlightLog) -> None:
    t = flight.t_s - (flight.t_s[0] if flight.t_s.size else 0.0)
    for k, sid in enumerate(flight.ids):
        ax.plot(t, np.linalg.norm(flight.vel_ned_mps[:, k, :2], axis=1), lw=1, label=f"vehicle {sid}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("speeds")
