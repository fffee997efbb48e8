"""Flight log: round trip through a real file, flushing so a crash loses at most a second."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from groundstation.engine.flightlog import FlightLogWriter, default_log_path, read_flight_log
from groundstation.engine.state import Event, Obstacle
from groundstation.errors import GroundStationError


def test_round_trip_keeps_positions_events_and_unknowns(tmp_path) -> None:
    path = tmp_path / "flight.jsonl"
    with FlightLogWriter(path) as log:
        log.header(mission="m", fleet=[1, 2], obstacles=(Obstacle(5.0, 1.0, 1.0, 3.0),), min_separation_m=1.5)
        for k in range(5):
            log.tick(
                k * 0.05,
                ids=[1, 2],
                pos_ned_m=[np.array([k, 0.0, -5.0]), None],
                vel_ned_mps=[[1.0, 0.0, 0.0], [0.0, float("nan"), 0.0]],
                min_separation_m=None,
                formation_error_m=0.5,
            )
        log.event(Event(0.1, "failsafe", "vehicle 2 lost", system_id=2, level="warning"))
    flight = read_flight_log(path)
    assert flight.ids == [1, 2] and flight.header["obstacles"] == [[5.0, 1.0, 1.0, 3.0]]
    assert flight.pos_ned_m.shape == (5, 2, 3)
    np.testing.assert_allclose(flight.pos_ned_m[:, 0, 0], [0, 1, 2, 3, 4])
    assert np.isnan(flight.pos_ned_m[:, 1]).all() and np.isnan(flight.vel_ned_mps[0, 1, 1])
    assert np.isnan(flight.min_separation_m).all() and flight.formation_error_m[0] == 0.5
    assert flight.events[0]["text"] == "vehicle 2 lost" and flight.events[0]["system_id"] == 2


def test_a_crash_loses_at_most_the_last_second(tmp_path) -> None:
    path = tmp_path / "crash.jsonl"
    log = FlightLogWriter(path)  # never closed: the process "crashes"
    log.header(mission="m", fleet=[1])
    for k in range(100):  # 5 s at 20 Hz
        log.tick(k * 0.05, ids=[1], pos_ned_m=[[k, 0, 0]], vel_ned_mps=[None])
    on_disk = read_flight_log(path)
    assert on_disk.t_s[-1] >= 4.95 - 1.0
    log.close()


def test_a_file_that_is_not_a_log_gives_one_clear_error(tmp_path) -> None:
    path = tmp_path / "mission.yaml"
    path.write_text("name: demo\n")
    with pytest.raises(GroundStationError, match="not a flight log"):
        read_flight_log(path)
    with pytest.raises(GroundStationError, match="no such flight log"):
        read_flight_log(tmp_path / "missing.jsonl")


def test_an_unnamed_flight_log_goes_to_a_fresh_timestamped_file_named_after_the_mission() -> None:
    at = datetime(2026, 12, 13, 1, 2, 3, tzinfo=UTC)
    assert default_log_path("demo", at) == Path("flight-logs/demo-20261213T010203Z.jsonl")
    assert default_log_path("corridor / north leg", at).name == "corridor_north_leg-20261213T010203Z.jsonl"
    assert default_log_path("demo", at) != default_log_path("demo", datetime(2026, 12, 13, 1, 2, 4, tzinfo=UTC))
