"""`groundstation fly --sim` as a user runs it: a subprocess that starts sim_stub as its own subprocess."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from sim_stub import free_port_blocks
from tests.flight.harness import MISSIONS

HOLD = "AUTO.LOITER"


def fly(*args: str, cwd: Path | None = None) -> subprocess.Popen[str]:
    gcs, _ = free_port_blocks(4)
    cmd = [sys.executable, "-m", "groundstation", "fly", *args, "--sim", "--gcs-base-port", str(gcs)]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        cwd=cwd,
    )


def last_truth(path: Path) -> dict[int, dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {r["system_id"]: r for r in rows}


def test_fly_sim_json_flies_the_corridor_and_writes_a_plottable_log(tmp_path) -> None:
    log = tmp_path / "corridor.jsonl"
    proc = fly(str(MISSIONS / "geofence-corridor.yaml"), "--json", "--log", str(log))
    try:
        out, err = proc.communicate(timeout=150)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-2000:]
    summary = json.loads(out)  # exactly one JSON object on stdout
    assert summary["ok"] and summary["steps_done"] == summary["steps_total"] == 5
    assert summary["min_separation_m"] >= 1.5
    assert "formation error" in err and "min sep" in err  # ~1 Hz progress on stderr
    plotted = subprocess.run(
        [sys.executable, "-m", "groundstation", "plot", str(log), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert plotted.returncode == 0, plotted.stderr
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_ctrl_c_in_flight_leaves_every_vehicle_holding(tmp_path) -> None:
    truth_log = tmp_path / "truth.jsonl"
    proc = fly(str(MISSIONS / "survey-line.yaml"), "--sim-truth-log", str(truth_log), cwd=tmp_path)
    try:
        deadline = time.monotonic() + 90
        assert proc.stderr is not None
        for line in proc.stderr:
            if "goto" in line:  # progress says the formation is on its way
                break
            assert time.monotonic() < deadline, "never reached the goto step"
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted: all vehicles hold" in out
    end = last_truth(truth_log)
    assert sorted(end) == [1, 2, 3, 4]
    assert all(r["mode"] == HOLD and r["armed"] and not r["landed"] for r in end.values()), end
    # Nothing lost: with no --log the flight was still logged, under ./flight-logs, up to the interruption.
    (log,) = (tmp_path / "flight-logs").glob("survey*.jsonl")
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[0]["type"] == "header"
    assert sum(r["type"] == "tick" for r in records) > 20 * 5  # at least the ~5 s of flight before Ctrl-C
    assert any(r["type"] == "event" and "hold" in r["text"].lower() for r in records)


def test_fly_without_vehicles_says_once_which_are_missing(tmp_path) -> None:
    gcs, _ = free_port_blocks(4)  # free ports, no emulator: nobody answers
    done = subprocess.run(
        [sys.executable, "-m", "groundstation", "fly", str(MISSIONS / "demo.yaml"), "--gcs-base-port", str(gcs)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=tmp_path,
    )
    assert done.returncode != 0
    assert "Traceback" not in done.stderr
    assert done.stderr.count("not found") == 1, done.stderr
    assert "vehicles 1, 2, 3, 4 not found" in done.stderr
    assert f"udpin://127.0.0.1:{gcs}" in done.stderr
