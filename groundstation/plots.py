"""PNG plots of a flight or a simulation (the paper's Figs. 8-10), with matplotlib's Agg canvas (no display).

Inputs are plain arrays so offline runs and flight logs plot alike: times ``t_s`` (T,), positions ``pos_ne_m`` and
velocities ``vel_ne_mps`` (T, n, 2) in the common (north, east) frame, one label per vehicle. Maps put east across
and north up.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from groundstation.core import Obstacles

_MAX_POINTS = 4000  # samples drawn per curve


def save_plots(
    out_dir: Path,
    t_s: np.ndarray,
    pos_ne_m: np.ndarray,
    vel_ne_mps: np.ndarray,
    labels: Sequence[str],
    *,
    leader_mask: np.ndarray | None = None,
    obstacles: Obstacles | None = None,
    path_ne_m: np.ndarray | None = None,
    geofence_ne_m: np.ndarray | None = None,
    geofence_radius_m: float | None = None,
    title: str = "",
) -> list[Path]:
    """Write trajectories.png, speeds.png, distances.png and separation.png into ``out_dir``; return their paths.

    ``geofence_ne_m`` (k, 2) polygon vertices or ``geofence_radius_m`` (circle around the origin) draw the fence."""
    out_dir.mkdir(parents=True, exist_ok=True)
    every = max(1, len(t_s) // _MAX_POINTS)
    t, pos, vel = t_s[::every], pos_ne_m[::every], vel_ne_mps[::every]
    drawings = {
        "trajectories.png": lambda ax: _trajectories(ax, pos, labels, leader_mask, obstacles, path_ne_m,
                                                           geofence_ne_m, geofence_radius_m),
        "speeds.png": lambda ax: _speeds(ax, t, vel, labels),
        "distances.png": lambda ax: _distances_to_first(ax, t, pos, labels),
        "separation.png": lambda ax: _min_separation(ax, t, pos),
    }
    written = []
    for name, draw in drawings.items():
        fig = Figure(figsize=(8, 6), dpi=100, layout="constrained")
        ax = fig.add_subplot()
        draw(ax)
        if title:
            fig.suptitle(title)
        path = out_dir / name
        fig.savefig(path)
        written.append(path)
    return written


def _trajectories(ax, pos: np.ndarray, labels: Sequence[str], leader_mask: np.ndarray | None,
                  obstacles: Obstacles | None, path_ne_m: np.ndarray | None,
                  geofence_ne_m: np.ndarray | None = None, geofence_radius_m: float | None = None) -> None:
    """Map of the tracks (east across, north up) with obstacles' collision and influence circles and the fence."""
    if geofence_ne_m is not None and len(geofence_ne_m):
        ax.add_patch(Polygon(np.asarray(geofence_ne_m)[:, ::-1], closed=True, fill=False, color="black", label="geofence"))
    if geofence_radius_m:
        ax.add_patch(Circle((0.0, 0.0), geofence_radius_m, fill=False, color="black", label="geofence"))
    if obstacles is not None:
        for (north, east), rc, ri in zip(obstacles.centers_ne_m, obstacles.collision_radius_m,
                                         obstacles.influence_radius_m, strict=True):
            ax.add_patch(Circle((east, north), ri, fill=False, linestyle="--", color="grey"))
            ax.add_patch(Circle((east, north), rc, color="grey", alpha=0.4))
    if path_ne_m is not None:
        ax.plot(path_ne_m[:, 1], path_ne_m[:, 0], color="black", linewidth=0.8, linestyle=":", label="planned centre")
    for i, label in enumerate(labels):
        leader = leader_mask is not None and bool(leader_mask[i])
        (line,) = ax.plot(pos[:, i, 1], pos[:, i, 0], linewidth=1.6 if leader else 1.0,
                          label=f"{label} ({'leader' if leader else 'follower'})" if leader_mask is not None else label)
        ax.plot(pos[0, i, 1], pos[0, i, 0], "o", color=line.get_color())
        ax.plot(pos[-1, i, 1], pos[-1, i, 0], "s", color=line.get_color())
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="east (m)", ylabel="north (m)", title="Trajectories (o start, s end)")
    ax.legend(fontsize="small")


def _speeds(ax, t: np.ndarray, vel: np.ndarray, labels: Sequence[str]) -> None:
    speed = np.linalg.norm(vel, axis=-1)
    for i, label in enumerate(labels):
        ax.plot(t, speed[:, i], label=label, linewidth=1.0)
    ax.set(xlabel="time (s)", ylabel="speed (m/s)", title="Horizontal speed")
    ax.legend(fontsize="small")


def _distances_to_first(ax, t: np.ndarray, pos: np.ndarray, labels: Sequence[str]) -> None:
    distance = np.linalg.norm(pos - pos[:, :1], axis=-1)
    for i, label in enumerate(labels[1:], start=1):
        ax.plot(t, distance[:, i], label=label, linewidth=1.0)
    ax.set(xlabel="time (s)", ylabel="distance (m)", title=f"Distance to {labels[0]}")
    ax.legend(fontsize="small")


def _min_separation(ax, t: np.ndarray, pos: np.ndarray) -> None:
    n = pos.shape[1]
    iu = np.triu_indices(n, 1)
    diff = pos[:, iu[0]] - pos[:, iu[1]]
    ax.plot(t, np.linalg.norm(diff, axis=-1).min(axis=1), color="tab:red")
    ax.set(xlabel="time (s)", ylabel="distance (m)", title="Minimum distance between two vehicles")
    ax.set_ylim(bottom=0)
