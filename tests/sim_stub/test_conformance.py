"""The emulator against PX4's own trace: the command sequence of tests/data/px4_sitl/events.csv (PX4 SITL, SIH,
system 1) replayed against sim_stub at the trace's times, with a pymavlink GCS on the wire (real MAVLink frames,
in virtual time so the 220 s sequence takes seconds): the same modes in the same order, the same COMMAND_ACK results
(both of PX4's DO_SET_MODE ACKs), STATUSTEXTs with the same meaning, and the timings of events_timing.json within
the tolerances below. What still differs is listed in sim_stub/README.md ("Differences from PX4")."""

from __future__ import annotations

import asyncio
import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from groundstation.sim.virtual_loop import run_virtual
from sim_stub import SwarmConfig, SwarmEngine, px4

DATA = Path(__file__).resolve().parents[1] / "data" / "px4_sitl"
SYSID = 1
GCS_PORT, VEHICLE_PORT = 14540, 14580  # virtual addresses (the in-memory network of the virtual-time loop)
PHYSICS_HZ = 100.0  # the emulator's default (at 50 Hz its landings take longer to detect)
SETPOINT_HZ = 20.0  # the recorder's setpoint stream (velocity 0, type_mask 0x5C7)
END_MARGIN_S = 12.0  # simulated after the trace's last command (its landing and disarm)
# Tolerances of the timings (seconds): PX4 ran at ~0.98 x wall clock, heartbeats are 1 Hz (a mode shows 0-1 s
# after the change), and the emulator's climb and descent are PX4's parameters, not SIH's thrust model.
ACK_LATENCY_MAX_S = 0.05  # PX4: 1-13 ms
HEARTBEAT_S = 1.0  # a mode shows in the next heartbeat
OFFBOARD_LOSS_TOL_S = 0.2  # PX4: the failsafe 1.05 s after the last setpoint (COM_OF_LOSS_T 1 s)
LAND_TO_DISARM_TOL_S = 2.5  # PX4: 6.5 s from NAV_LAND (2.5 m) to "Disarmed by landing"

# STATUSTEXT meanings: the first pattern a text matches (PX4's and the emulator's wordings of the same thing).
MEANINGS = (
    ("armed", r"^Armed by external command"), ("disarmed by command", r"^Disarmed by external command"),
    ("preflight disarm", r"Disarmed by auto preflight disarming"), ("landed disarm", r"^Disarmed by landing"),
    ("landing detected", r"^Landing detected"), ("takeoff detected", r"^Takeoff detected"),
    ("takeoff altitude", r"^Using default takeoff altitude"), ("landing", r"^Landing at current position"),
    ("returning", r"^Returning to launch"), ("rtl land", r"^RTL: land at destination"),
    ("offboard unavailable", r"^Switching to Offboard is currently not available"),
    ("arming denied: health", r"^Arming denied: Resolve system health failures fir"),
    ("disarming denied", r"^Disarming denied: not landed"), ("failsafe", r"^Failsafe"),
)


def meaning(text: str) -> str | None:
    return next((name for name, pattern in MEANINGS if re.search(pattern, text)), None)


@dataclass(frozen=True)
class Row:
    t_s: float
    kind: str
    detail: str


def trace() -> list[Row]:
    with open(DATA / "events.csv", newline="", encoding="utf-8") as f:
        return [Row(float(r["t_s"]), r["kind"], r["detail"]) for r in csv.DictReader(f) if r["sysid"] == str(SYSID)]


def px4_mode(name: str) -> str:
    """The trace's mode names (pymavlink's AUTO_LOITER) as the emulator's (PX4's AUTO.LOITER)."""
    return name.replace("AUTO_", "AUTO.")


def command_of(detail: str) -> tuple[int, list[float]]:
    """'NAV_TAKEOFF(22) [0,0,0,nan,nan,nan,nan]' -> (22, params)."""
    match = re.match(r"\w+\((\d+)\) \[(.*)\]", detail)
    assert match, detail
    return int(match[1]), [float(x) for x in match[2].split(",")]


def ack_of(detail: str) -> tuple[int, int]:
    """'DO_SET_MODE(176) ACCEPTED(0) ...' -> (176, 0)."""
    match = re.match(r"\w+\((\d+)\) \w+\((\d+)\)", detail)
    assert match, detail
    return int(match[1]), int(match[2])


@dataclass
class Recording:
    """What one side saw: modes (every heartbeat's, or PX4's changes), ACKs per command sent, STATUSTEXT meanings,
    all with times (the trace's clock: seconds since the recorder started)."""

    modes: list[tuple[float, str]] = field(default_factory=list)
    acks: list[list[int]] = field(default_factory=list)  # per command sent, in order: every ACK result
    ack_times: list[list[float]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    commands: list[tuple[float, int]] = field(default_factory=list)

    def modes_after(self, t_s: float) -> list[str]:
        """The modes seen after ``t_s``, consecutive repeats merged."""
        out: list[str] = []
        for t, m in self.modes:
            if t > t_s and (not out or out[-1] != m):
                out.append(m)
        return out

    def texts_within(self, t0_s: float, t1_s: float) -> list[str]:
        return [m for t, m in self.texts if t0_s < t <= t1_s]

    def acks_within(self, t0_s: float, t1_s: float) -> list[tuple[str, list[int]]]:
        return [(mavlink.enums["MAV_CMD"][c].name, acks) for (t, c), acks in zip(self.commands, self.acks)
                if t0_s <= t < t1_s]


def px4_recording(rows: list[Row]) -> Recording:
    rec = Recording()
    for row in rows:
        if row.kind == "MODE":
            rec.modes.append((row.t_s, px4_mode(row.detail.split(" -> ")[1])))
        elif row.kind == "CMD":
            rec.commands.append((row.t_s, command_of(row.detail)[0]))
            rec.acks.append([])
            rec.ack_times.append([])
        elif row.kind == "ACK" and rec.acks:
            command, result = ack_of(row.detail)
            assert command == rec.commands[-1][1]
            rec.acks[-1].append(result)
            rec.ack_times[-1].append(row.t_s)
        elif row.kind == "STATUSTEXT" and (m := meaning(row.detail.split("] ", 1)[1])):
            rec.texts.append((row.t_s, m))
    return rec


class _Engine(SwarmEngine):
    """The emulator on the virtual clock."""

    def __init__(self, config: SwarmConfig) -> None:
        self._loop = asyncio.get_running_loop()
        super().__init__(config)

    def now_s(self) -> float:
        return self._loop.time()


class Gcs(asyncio.DatagramProtocol):
    """A pymavlink ground station (system 245/190, 1 Hz GCS heartbeat) recording what the vehicle sends."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.mav.robust_parsing = True
        self.rec = Recording()
        self.transport: asyncio.DatagramTransport | None = None
        self.streaming = False

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = self.loop.time()
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.rec.modes.append((now, px4.mode_name(msg.custom_mode)))
            elif kind == "COMMAND_ACK" and self.rec.acks and msg.command == self.rec.commands[-1][1]:
                self.rec.acks[-1].append(msg.result)
                self.rec.ack_times[-1].append(now)
            elif kind == "STATUSTEXT" and (m := meaning(msg.text)):
                self.rec.texts.append((now, m))

    def send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.transport is not None
        self.transport.sendto(msg.pack(self.mav), ("127.0.0.1", VEHICLE_PORT))

    def command(self, command: int, params: list[float]) -> None:
        self.rec.commands.append((self.loop.time(), command))
        self.rec.acks.append([])
        self.rec.ack_times.append([])
        self.send(mavlink.MAVLink_command_long_message(SYSID, 1, command, 0, *params))

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        self.loop.call_later(1.0, self.heartbeat)

    def setpoint(self) -> None:
        if self.streaming:
            self.send(mavlink.MAVLink_set_position_target_local_ned_message(
                0, SYSID, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x5C7, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0))
            self.loop.call_later(1.0 / SETPOINT_HZ, self.setpoint)

    def start_stream(self) -> None:
        if not self.streaming:
            self.streaming = True
            self.setpoint()


def stock_params() -> dict[str, float]:
    """The parameters PX4 SITL read back (params.json) that the emulator has."""
    read = json.loads((DATA / "params.json").read_text(encoding="utf-8"))
    values = {**read["requested"], **read["extra"]}
    return {name: float(v) for name, v in values.items() if name in px4.PARAMS and v is not None}


# The trace in two scenes, each replayed on a fresh emulator: PX4's vehicle was displaced horizontally before its
# returns (PX4 itself says "RTL: start return ... (4 m above destination)" after the offboard loss and was 21.5 m from
# home at the later RTL, with no command moving it), so the emulator, near home, lands from its first return
# while PX4 was still in the air when the next command came. Scene A: from boot to that failsafe. Scene B: from the
# next command (HOLD while in the air) to the end, after a take-off of its own before the window.
OFFBOARD_LOSS_END_S = 36.5  # scene A ends here (the failsafe's RTL heartbeat, before the return's landing)
SCENE_B_START_S = 43.0  # scene B compares from here (the trace's next command: 43.79 s)
SCENE_B_PREFIX = ((5.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0] + [0.0] * 6),
                  (6.0, mavlink.MAV_CMD_NAV_TAKEOFF, [0.0] * 3 + [math.nan] * 4))


async def replay(rows: list[Row], prefix: tuple[tuple[float, int, list[float]], ...] = ()) -> Recording:
    """Send the rows' commands and setpoint streams at their trace times (after ``prefix``: (time, command,
    params)), simulate until the last command's consequences are over, and record what the GCS saw."""
    loop = asyncio.get_running_loop()
    engine = _Engine(SwarmConfig(count=1, gcs_base_port=GCS_PORT, vehicle_base_port=VEHICLE_PORT, seed=1,
                                 params=stock_params(), physics_hz=PHYSICS_HZ,
                                 profile="light", response="fast"))  # the mode machine is the same; cheaper
    await engine.open()
    gcs = Gcs(loop)
    gcs.transport, _ = await loop.create_datagram_endpoint(lambda: gcs, local_addr=("127.0.0.1", GCS_PORT))
    dt = 1.0 / PHYSICS_HZ
    t0 = loop.time()

    def tick(k: int) -> None:
        engine.tick(t0 + k * dt, dt)
        loop.call_at(t0 + (k + 1) * dt, tick, k + 1)

    tick(0)
    gcs.heartbeat()
    for t_s, command, params in prefix:
        loop.call_at(t0 + t_s, gcs.command, command, params)
    for row in rows:
        if row.kind == "CMD":
            loop.call_at(t0 + row.t_s, gcs.command, *command_of(row.detail))
        elif row.kind == "NOTE" and row.detail.startswith("setpoint stream START"):
            loop.call_at(t0 + row.t_s, gcs.start_stream)
        elif row.kind == "NOTE" and row.detail.startswith("setpoint stream STOP"):
            loop.call_at(t0 + row.t_s, setattr, gcs, "streaming", False)
    last = max(r.t_s for r in rows if r.kind == "CMD")
    await asyncio.sleep(last + END_MARGIN_S)
    gcs.transport.close()
    engine.close()
    rec = gcs.rec  # in the trace's clock: the emulator booted when the recorder started
    rec.modes = [(t - t0, m) for t, m in rec.modes]
    rec.texts = [(t - t0, m) for t, m in rec.texts]
    rec.commands = [(t - t0, c) for t, c in rec.commands]
    rec.ack_times = [[t - t0 for t in times] for times in rec.ack_times]
    return rec


@dataclass(frozen=True)
class Scenes:
    px4: Recording
    a: Recording  # the emulator from boot to the offboard-loss failsafe
    b: Recording  # the emulator from SCENE_B_START_S on


@pytest.fixture(scope="module")
def scenes() -> Scenes:
    rows = trace()
    scene_a = [r for r in rows if r.t_s < OFFBOARD_LOSS_END_S]
    scene_b = [r for r in rows if r.t_s >= SCENE_B_START_S]
    return Scenes(px4_recording(rows), run_virtual(replay(scene_a)), run_virtual(replay(scene_b, SCENE_B_PREFIX)))


def test_the_same_modes_in_the_same_order(scenes):
    px4_side = scenes.px4
    px4_a = [m for t, m in px4_side.modes if t < OFFBOARD_LOSS_END_S]
    assert scenes.a.modes_after(0.0)[: len(px4_a)] == px4_a
    assert [m for t, m in scenes.a.modes if t < OFFBOARD_LOSS_END_S][-1] == "AUTO.RTL"  # COM_OBL_RC_ACT 0, no RC
    first_b = next(t for t, _ in px4_side.commands if t >= SCENE_B_START_S)
    assert scenes.b.modes_after(first_b) == px4_side.modes_after(first_b)


def test_every_command_gets_the_same_acks_as_from_px4(scenes):
    px4_side = scenes.px4
    assert scenes.a.acks_within(0.0, OFFBOARD_LOSS_END_S) == px4_side.acks_within(0.0, OFFBOARD_LOSS_END_S)
    assert scenes.b.acks_within(SCENE_B_START_S, math.inf) == px4_side.acks_within(SCENE_B_START_S, math.inf)
    set_mode = [acks for _, acks in scenes.b.acks_within(SCENE_B_START_S, math.inf) if acks and len(acks) > 1]
    assert set_mode and all(acks[0] == mavlink.MAV_RESULT_ACCEPTED for acks in set_mode)
    for rec in (scenes.a, scenes.b):
        latencies = [times[0] - t for (t, _), times in zip(rec.commands, rec.ack_times)]
        assert max(latencies) < ACK_LATENCY_MAX_S


def _failsafe_s(rec: Recording) -> float:
    return next(t for t, m in rec.texts if m == "failsafe")


def _until_failsafe(rec: Recording) -> list[str]:
    texts = [m for _, m in rec.texts]
    return texts[: texts.index("failsafe") + 1]


def test_statustexts_say_the_same_things_in_the_same_order(scenes):
    px4_side = scenes.px4
    assert _until_failsafe(scenes.a) == _until_failsafe(px4_side)
    first_b = next(t for t, _ in px4_side.commands if t >= SCENE_B_START_S)
    assert scenes.b.texts_within(first_b, math.inf) == px4_side.texts_within(first_b, math.inf)


def _after(modes: list[tuple[float, str]], t_s: float, mode: str) -> float:
    return next(t for t, m in modes if t >= t_s and m == mode) - t_s


def test_takeoff_offboard_loss_and_landing_take_as_long_as_on_px4(scenes):
    timing = json.loads((DATA / "events_timing.json").read_text(encoding="utf-8"))
    a, b = scenes.a, scenes.b
    # take-off to LOITER: the emulator's is quicker than PX4's (no spool-up and take-off ramp; README), never slower
    t_takeoff = next(t for t, c in a.commands if c == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert _after(a.modes, t_takeoff, "AUTO.LOITER") < timing["takeoff"]["cmd_to_LOITER_hb_s"] + HEARTBEAT_S
    # the setpoint stream stopped in OFFBOARD: the failsafe's STATUSTEXT after COM_OF_LOSS_T
    stop = next(r.t_s for r in trace() if r.kind == "NOTE" and r.detail.startswith("setpoint stream STOP"))
    assert _failsafe_s(a) - stop == pytest.approx(
        timing["offboard_loss"]["last_setpoint_to_failsafe_event_px4_s"], abs=OFFBOARD_LOSS_TOL_S)
    t_land = next(t for t, c in b.commands if c == mavlink.MAV_CMD_NAV_LAND)
    disarmed = next(t for t, m in b.texts if m == "landed disarm" and t > t_land)
    assert disarmed - t_land == pytest.approx(timing["land_from_offboard_streaming"]["cmd_to_disarm_event_s"],
                                              abs=LAND_TO_DISARM_TOL_S)
