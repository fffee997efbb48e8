"""Flight log: one JSON object per line (a header, then every tick and every event), flushed at least every second.

Record types (``"type"`` key):

- ``header``: ``mission``, ``fleet`` (system ids in slot order), ``obstacles`` ([north_m, east_m, collision_radius_m,
  influence_radius_m]), ``geofence_ned_m`` (polygon [[north, east], ...]), ``geofence_radius_m``, ``min_separation_m``.
- ``tick``: ``t`` (station seconds), ``ids``, ``pos_ned_m`` / ``vel_ned_mps`` (per vehicle, null when unknown),
  ``cmd_ned_mps`` (velocity sent, null when none), ``slots_ned_m``, ``formation``, ``min_separation_m``,
  ``formation_error_m``, ``lateness_s``.
- ``event``: ``t``, ``kind``, ``text``, ``system_id``, ``level``.

A crash loses at most the last second: the writer flushes when a second of station time has passed since the last
flush, and at once on warning/error events.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

from groundstation.engine.state import Event, Obstacle
from groundstation.errors import GroundStationError

FLUSH_INTERVAL_S = 1.0
DEFAULT_LOG_DIR = Path("flight-logs")


def default_log_path(mission_name: str, now: datetime | None = None) -> Path:
    """Where a flight is logged when the operator names no file: ``flight-logs/<mission>-<UTC time>.jsonl``
    under the working directory (every flight is logged; nothing is overwritten)."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", mission_name).strip("_") or "mission"
    return DEFAULT_LOG_DIR / f"{safe}-{stamp}.jsonl"


class FlightLogWriter:
    """Appends records to a JSON-lines file. Use as a context manager; ``close`` flushes."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] = self.path.open("w", encoding="utf-8")
        self._last_flush_s: float | None = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def header(
        self,
        *,
        mission: str,
        fleet: list[int],
        obstacles: tuple[Obstacle, ...] = (),
        geofence_ned_m: tuple[tuple[float, float], ...] = (),
        geofence_radius_m: float | None = None,
        min_separation_m: float | None = None,
    ) -> None:
        self._write(
            {
                "type": "header",
                "mission": mission,
                "fleet": fleet,
                "obstacles": [
                    [o.north_m, o.east_m, o.collision_radius_m, o.influence_radius_m] for o in obstacles
                ],
                "geofence_ned_m": [list(p) for p in geofence_ned_m],
                "geofence_radius_m": geofence_radius_m,
                "min_separation_m": min_separation_m,
            }
        )
        self._file.flush()

    def tick(self, time_s: float, **fields: Any) -> None:
        """One control tick; ``fields`` as documented in the module docstring (numpy arrays allowed)."""
        self._write({"type": "tick", "t": time_s, **{k: _plain(v) for k, v in fields.items()}})
        self._maybe_flush(time_s)

    def event(self, event: Event) -> None:
        self._write({"type": "event", **asdict(event)} | {"t": event.time_s})
        if event.level != "info":
            self._file.flush()
        self._maybe_flush(event.time_s)

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def _write(self, record: dict[str, Any]) -> None:
        if not self._file.closed:
            self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")

    def _maybe_flush(self, time_s: float) -> None:
        if self._last_flush_s is None or time_s - self._last_flush_s >= FLUSH_INTERVAL_S:
            self._file.flush()
            self._last_flush_s = time_s


def _plain(value: Any) -> Any:
    """JSON-friendly copy: arrays to lists, NaN/inf to null, recursively."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


@dataclass
class FlightLog:
    """A log read back. Arrays: ``t_s`` (T,), ``pos_ned_m`` / ``vel_ned_mps`` (T, N, 3) with NaN where unknown."""

    header: dict[str, Any]
    ids: list[int]
    t_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    min_separation_m: np.ndarray  # (T,) NaN where unknown
    formation_error_m: np.ndarray  # (T,)
    events: list[dict[str, Any]] = field(default_factory=list)


def _records(path: Path) -> Iterator[dict[str, Any]]:
    with Path(path).open(encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError as exc:
                if line.endswith("\n"):
                    raise GroundStationError(f"{path}:{line_no}: not a flight log line ({exc.msg})") from exc
                return  # a crash can leave one half-written last line


def _vectors(rows: list[list[Any] | None], n: int) -> np.ndarray:
    out = np.full((n, 3), np.nan)
    for i, row in enumerate(rows[:n]):
        if row is not None:
            out[i] = [np.nan if x is None else x for x in row]
    return out


def read_flight_log(path: Path) -> FlightLog:
    """Read a log written by :class:`FlightLogWriter`; GroundStationError if it is not one."""
    if not Path(path).is_file():
        raise GroundStationError(f"{path}: no such flight log")
    header: dict[str, Any] | None = None
    ticks: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    for rec in _records(path):
        kind = rec.get("type")
        if kind == "header":
            header = rec
        elif kind == "tick":
            ticks.append(rec)
        elif kind == "event":
            events.append(rec)
    if header is None:
        raise GroundStationError(f"{path}: not a flight log (no header line)")
    ids = list(header["fleet"])
    n = len(ids)

    def column(key: str) -> np.ndarray:
        return np.array([np.nan if t.get(key) is None else t[key] for t in ticks], dtype=float)

    return FlightLog(
        header=header,
        ids=ids,
        t_s=column("t"),
        pos_ned_m=np.array([_vectors(t["pos_ned_m"], n) for t in ticks]).reshape(-1, n, 3),
        vel_ned_mps=np.array([_vectors(t["vel_ned_mps"], n) for t in ticks]).reshape(-1, n, 3),
        min_separation_m=column("min_separation_m"),
        formation_error_m=column("formation_error_m"),
        events=events,
    )
