"""Run a mission offline and write its outputs: CSV of states, PNG plots and a JSON-ready summary."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from groundstation.mission.schema import Mission
from groundstation.plots import save_plots
from groundstation.sim.offline import SimulationResult, simulate, write_csv


def simulate_to_files(mission: Mission, out_dir: Path, *, rotation: bool = True) -> dict[str, Any]:
    """Simulate ``mission``, write states.csv and the plots into ``out_dir``; return the summary."""
    result = simulate(mission, rotation=rotation)
    files = [write_csv(result, out_dir / "states.csv"), *_plots(result, out_dir, mission.name)]
    return {
        "mission": mission.name,
        "rotation": rotation,
        "system_ids": list(result.system_ids),
        **dataclasses.asdict(result.metrics),
        "files": [str(f) for f in files],
    }


def _plots(result: SimulationResult, out_dir: Path, title: str) -> list[Path]:
    return save_plots(out_dir, result.t_s, result.pos_ne_m, result.vel_ne_mps,
                      [f"UAV {sid}" for sid in result.system_ids], leader_mask=result.leader_mask,
                      obstacles=result.obstacles, path_ne_m=result.path_ne_m, title=title)


def format_summary(summary: dict[str, Any]) -> str:
    """A few human lines from ``simulate_to_files``'s summary."""
    ids = summary["system_ids"]
    arrival = summary["time_to_target_s"]
    lo, hi = summary["follower_speed_mps"]
    lines = [
        (f"{summary['mission']}: {summary['duration_s']:.1f} s simulated in {summary['steps']} steps "
         f"({summary['compute_s']:.2f} s compute){'' if summary['rotation'] else ', rotational force off'}"),
        f"  collisions: {summary['collisions']}   min separation: {summary['min_separation_m']:.1f} m",
        "  closest approach to obstacle centres: "
        + (", ".join(f"{d:.1f} m" for d in summary["min_obstacle_distance_m"]) or "no obstacles"),
        "  final distance from vehicle 1: "
        + ", ".join(f"{sid}: {d:.1f} m" for sid, d in zip(ids, summary["final_distance_from_1_m"], strict=True)),
        (f"  target: {'reached at ' + format(arrival, '.1f') + ' s' if arrival is not None else 'NOT reached'}"
         f" (final slot error {summary['final_slot_error_m']:.2f} m)"),
        f"  follower speed: {lo:.1f} to {hi:.1f} m/s",
        f"  wrote {len(summary['files'])} files to {Path(summary['files'][0]).parent}",
    ]
    return "\n".join(lines)
