"""The `python -m sim_stub` process: start-up lines, refusals, control channel, truth log, clean shutdown."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from sim_stub import Swarm, SwarmProcess, free_port_blocks
from sim_stub.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim_stub", *args], capture_output=True, text=True, timeout=30,
                          check=False)


def test_refuses_a_taken_port_with_one_clear_line():
    gcs, veh = free_port_blocks(2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", veh + 1))
        result = run_cli("--vehicles", "2", "--gcs-base-port", str(gcs), "--vehicle-base-port", str(veh))
    assert result.returncode == 2
    assert f"port {veh + 1} (vehicle 2) is already in use" in result.stderr
    assert "Traceback" not in result.stderr


def test_rejects_a_bad_layout_without_traceback():
    result = run_cli("--vehicles", "3", "--layout", "0,0;5,5")
    assert result.returncode == 2
    assert "expected 3 north,east pairs" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("args", [
    ["--home", "nan,8.5,488"], ["--home", "47.4,8.5,inf"], ["--home", "91,8.5,488"], ["--layout", "line:nan"],
    ["--layout", "0,0;nan,1;0,2"], ["--layout", "line:1e400"], ["--physics-hz", "nan"], ["--latency-ms", "inf"],
    ["--loss-up", "nan"], ["--param", "MPC_XY_VEL_MAX=nan"], ["--fault", "1:gps_loss:after_s=inf"],
    ["--ground-alt", "0,nan,1"],
], ids=lambda a: "=".join(a))
def test_refuses_a_number_that_is_not_finite_naming_the_option(args: list[str]) -> None:
    """Checked before anything binds a port or starts: exit 2, the option named, no traceback."""
    result = CliRunner().invoke(main, ["--vehicles", "3", *args])
    assert result.exit_code == 2, result.output
    assert args[0] in result.output and "Traceback" not in result.output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit)


def test_rejects_ground_altitudes_for_the_wrong_number_of_vehicles():
    result = run_cli("--vehicles", "3", "--ground-alt", "0,1")
    assert result.returncode == 2
    assert "expected 3 altitudes, got 2" in result.stderr and "Traceback" not in result.stderr


def test_subprocess_serves_truth_faults_and_log_then_stops_cleanly(tmp_path):
    gcs, veh = free_port_blocks(3)
    log_path = tmp_path / "truth.csv"
    swarm = SwarmProcess(count=3, gcs_base_port=gcs, vehicle_base_port=veh, system_id_offset=10,
                         layout_ne_m=[(0, 0), (5, 0), (0, 5)], ground_alt_m=[0.0, 1.0, -3.0],
                         truth_log=str(log_path), profile="light")
    with swarm:
        assert [line.split(":")[0] for line in swarm.ready_lines[:3]] == [f"vehicle {i} ready" for i in range(3)]
        assert f"system id 12, udp 127.0.0.1:{veh + 1} -> 127.0.0.1:{gcs + 1}" in swarm.ready_lines[1]
        truth = swarm.truth()
        assert [t.system_id for t in truth] == [11, 12, 13]
        assert truth[1].pos_ned_m == (5.0, 0.0, -1.0) and truth[2].pos_ned_m == (0.0, 5.0, 3.0)  # on their ground
        swarm.inject(12, "refuse_arming", reason="accelerometer not calibrated")
        assert swarm.vehicle(12).faults == ("refuse_arming",) and swarm.vehicle(11).faults == ()
        time.sleep(1.5)  # the log flushes at least every second
        rows = list(csv.DictReader(log_path.open()))
        assert {row["system_id"] for row in rows} == {"11", "12", "13"}
        assert any(row["faults"] == "refuse_arming" and row["system_id"] == "12" for row in rows)
        assert any("vehicle 12: fault refuse_arming" in line for line in swarm.log_lines)
    assert swarm.returncode == 0


def test_in_process_swarm_writes_jsonl_truth_and_frees_its_ports(tmp_path):
    gcs, veh = free_port_blocks(2)
    log_path = tmp_path / "truth.jsonl"
    with Swarm(count=2, gcs_base_port=gcs, vehicle_base_port=veh, truth_log=str(log_path), truth_log_hz=20) as swarm:
        swarm.wait_until(lambda truth: truth[0].time_s > 1.2, 5, "1.2 s of emulation")
        rows = [json.loads(line) for line in log_path.read_text().splitlines()]
        assert {row["system_id"] for row in rows} == {1, 2}
        assert rows[-1]["pos_ned_m"] in ([0.0, 0.0, 0.0], [0.0, 3.0, 0.0]) and rows[-1]["mode"] == "AUTO.LOITER"
    for port in (veh, veh + 1):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
            again.bind(("127.0.0.1", port))  # released on exit


def test_the_emulator_process_dies_with_the_process_that_started_it():
    gcs, veh = free_port_blocks(1)
    parent = subprocess.Popen(
        [sys.executable, "-c", ("import time; from sim_stub import SwarmProcess; "
         f"s = SwarmProcess(count=1, gcs_base_port={gcs}, vehicle_base_port={veh}); print(s.pid, flush=True); "
         "time.sleep(60)")], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        child = int(parent.stdout.readline())
        assert _alive(child)
    finally:
        parent.kill()  # SIGKILL: no cleanup code of the parent runs
        parent.wait()
        parent.stdout.close()
    deadline = time.monotonic() + 15
    while _alive(child):
        assert time.monotonic() < deadline, "the emulator outlived its parent"
        time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
