"""Ground truth: per-vehicle snapshots and the truth log (CSV or JSON lines, flushed every second)."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """What one emulated vehicle really does, in the common NED frame around the first vehicle's home."""

    time_s: float  # emulator time (s since start)
    system_id: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    yaw_deg: float
    armed: bool
    mode: str  # PX4 mode name, e.g. "AUTO.LOITER", "OFFBOARD"
    landed: bool
    battery_remaining: float  # fraction 0..1
    gps_ok: bool
    setpoints_received: int  # SET_POSITION_TARGET_LOCAL_NED accepted so far
    faults: tuple[str, ...]

    @property
    def altitude_m(self) -> float:
        """Height above the common frame's origin (up positive)."""
        return -self.pos_ned_m[2]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VehicleTruth:
        return cls(**{**data, "pos_ned_m": tuple(data["pos_ned_m"]), "vel_ned_mps": tuple(data["vel_ned_mps"]),
                      "faults": tuple(data["faults"])})


CSV_FIELDS = ("time_s", "system_id", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "yaw_deg",
              "armed", "mode", "landed", "battery_remaining", "faults")


class TruthLog:
    """Writes truth rows to a .csv file or, for .jsonl/.json names, JSON lines; flushes at least every second."""

    def __init__(self, path: str) -> None:
        self._file = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed by close()
        self._jsonl = path.endswith((".jsonl", ".json"))
        self._csv = None if self._jsonl else csv.writer(self._file)
        if self._csv:
            self._csv.writerow(CSV_FIELDS)
        self._last_flush = time.monotonic()

    def write(self, rows: list[VehicleTruth]) -> None:
        for row in rows:
            if self._csv is None:
                self._file.write(json.dumps(row.to_dict()) + "\n")
            else:
                self._csv.writerow((row.time_s, row.system_id, *(round(c, 3) for c in row.pos_ned_m),
                                    *(round(c, 3) for c in row.vel_ned_mps), round(row.yaw_deg, 1), int(row.armed),
                                    row.mode, int(row.landed), row.battery_remaining, "|".join(row.faults)))
        if time.monotonic() - self._last_flush >= 1.0:
            self._file.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        self._file.close()
