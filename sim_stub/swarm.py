"""The emulator engine: N vehicles served by one asyncio loop (datagram endpoints, fixed-rate physics,
telemetry, link faults, ground truth)."""

from __future__ import annotations

import asyncio
import errno
import logging
import math
import random
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_stub import kinematics, links, px4
from sim_stub.geo import Geodetic, local_frame, ned_to_geodetic
from sim_stub.telemetry import Telemetry
from sim_stub.truth import TruthLog, VehicleTruth
from sim_stub.vehicle import Outputs, Report, Vehicle
from sim_stub.wire import Framer, Outbox, Parser, Signer

log = logging.getLogger("sim_stub")

PX4_HOME = Geodetic(47.397742, 8.545594, 488.0)
_IDLE_OUTPUTS = Outputs(np.zeros(3), math.nan, False, False)  # a rebooting vehicle's (or a failed controller's)
FLIGHT_DRAIN_PER_S = 1.0 / 1200.0  # a full battery lasts 20 min in the air
IDLE_DRAIN_PER_S = 1.0 / 7200.0


class PortInUseError(OSError):
    """A UDP/TCP port the emulator must bind is taken."""

    def __init__(self, port: int, what: str) -> None:
        super().__init__(errno.EADDRINUSE, f"port {port} ({what}) is already in use")
        self.port = port


@dataclass
class LinkFaults:
    """Link faults of one vehicle; `up` is GCS -> vehicle, `down` vehicle -> GCS."""

    loss_up_pct: float = 0.0
    loss_down_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    down: bool = False


@dataclass(frozen=True)
class FaultSpec:
    """A fault to apply at start: system id (0 = every vehicle), fault name, its parameters."""

    system_id: int
    fault: str
    params: dict[str, float | str] = field(default_factory=dict)


@dataclass
class SwarmConfig:
    """Everything that defines an emulated swarm."""

    count: int = 4
    gcs_base_port: int = 14540  # vehicle i sends to 127.0.0.1:(gcs_base_port + i)
    vehicle_base_port: int = 14580  # vehicle i sends from 127.0.0.1:(vehicle_base_port + i)
    system_id_offset: int = 0  # vehicle i has system id offset + i + 1
    home: Geodetic = PX4_HOME  # first vehicle's home; origin of the common NED frame
    layout_ne_m: list[tuple[float, float]] | None = None  # per-vehicle (north, east) start offsets
    line_spacing_m: float = 3.0  # default layout: a line to the east
    # Per-vehicle ground (home) altitude above the first home, metres up: fields are not flat and GPS altitudes
    # scatter by metres (each vehicle's take-off, hold and RTL are relative to its own home, as in PX4).
    ground_alt_m: list[float] | None = None
    profile: str = "px4"  # telemetry rates: "px4" or "light"
    physics_hz: float = 100.0
    gps_lock_delay_s: float = 0.0
    params: dict[str, float | int] = field(default_factory=dict)
    faults: list[FaultSpec] = field(default_factory=list)  # applied at start
    truth_log: str | None = None
    truth_log_hz: float = 10.0
    seed: int | None = None  # packet loss/jitter and, per vehicle, the estimate errors
    # Velocity response ("px4": PX4's controller on the SIH quadcopter; "fast": a responsive first-order lag; see
    # sim_stub/kinematics.py): one for every vehicle, or {system_id: response} with 0 = every other vehicle.
    response: str | dict[int, str] = kinematics.DEFAULT_RESPONSE
    estimate_errors: bool | None = None  # EKF-like errors in what vehicles report; None: on exactly for "px4"
    link: str = "udp"  # "udp" (one port per vehicle) or one link for all vehicles: see sim_stub/links.py
    signing_key: bytes | None = None  # 32 bytes: MAVLink 2 signing of everything sent, unsigned frames refused

    def responses(self) -> list[str]:
        """The velocity response of each vehicle (in system-id order); ValueError for unknown ones."""
        spec = {0: self.response} if isinstance(self.response, str) else dict(self.response)
        default = spec.pop(0, kinematics.DEFAULT_RESPONSE)
        ids = range(self.system_id_offset + 1, self.system_id_offset + self.count + 1)
        stray = set(spec) - set(ids)
        if stray:
            raise ValueError(f"response for unknown system id(s) {sorted(stray)}")
        out = [spec.get(sysid, default) for sysid in ids]
        unknown = set(out) - set(kinematics.RESPONSES)
        if unknown:
            raise ValueError(f"unknown response {min(unknown)!r} (one of {', '.join(kinematics.RESPONSES)})")
        return out

    def response_arg(self) -> str:
        """`--response` of `python -m sim_stub` for this config (e.g. "px4" or "fast,2=px4")."""
        if isinstance(self.response, str):
            return self.response
        spec = dict(self.response)
        head = [spec.pop(0)] if 0 in spec else []
        return ",".join(head + [f"{sysid}={name}" for sysid, name in sorted(spec.items())])

    def start_ne_m(self) -> list[tuple[float, float]]:
        """(north, east) start offset of each vehicle in the common frame, metres."""
        if self.layout_ne_m is not None:
            if len(self.layout_ne_m) != self.count:
                raise ValueError(f"layout has {len(self.layout_ne_m)} positions for {self.count} vehicles")
            return list(self.layout_ne_m)
        return [(0.0, i * self.line_spacing_m) for i in range(self.count)]

    def start_ned_m(self) -> np.ndarray:
        """(N, 3) start position of each vehicle in the common NED frame (down = minus its ground altitude)."""
        ground = [0.0] * self.count if self.ground_alt_m is None else list(self.ground_alt_m)
        if len(ground) != self.count:
            raise ValueError(f"ground_alt_m has {len(ground)} altitudes for {self.count} vehicles")
        return np.array([[north, east, -up] for (north, east), up in zip(self.start_ne_m(), ground)], dtype=float)


FAULTS = (
    "packet_loss", "latency", "link_down", "link_up", "telemetry_freeze", "telemetry_unfreeze", "gps_loss",
    "gps_restore", "refuse_arming", "allow_arming", "low_battery", "reboot", "clear",
)


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, swarm: SwarmEngine, index: int) -> None:
        self.swarm, self.index = swarm, index

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.swarm.receive(self.index, data, addr)


class SwarmEngine:
    """All vehicles of one emulator process, on the running asyncio loop."""

    def __init__(self, config: SwarmConfig, on_event: Callable[[str], None] | None = None) -> None:
        if not 1 <= config.count <= 250 or config.system_id_offset + config.count > 250:
            raise ValueError("system ids must stay within 1..250")
        if config.profile not in ("px4", "light"):
            raise ValueError(f"unknown telemetry profile {config.profile!r} (px4 or light)")
        if config.truth_log and not 1.0 <= config.truth_log_hz <= 100.0:
            raise ValueError("truth_log_hz must be within 1..100 (the log is flushed at least every second)")
        if config.link not in links.KINDS:
            raise ValueError(f"unknown link {config.link!r} (one of {', '.join(links.KINDS)})")
        if config.signing_key is not None and len(config.signing_key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        unknown = set(config.params) - set(px4.PARAMS)
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        self.config = config
        self._on_event = on_event
        self._rng = random.Random(config.seed)
        self._t0 = time.monotonic()
        self.events: deque[tuple[float, int, str]] = deque(maxlen=5000)
        n = config.count
        start = config.start_ned_m()
        self._ground_down_m = start[:, 2].copy()
        self.responses = config.responses()
        kinematics.compile_kernels()
        # The setpoint history spans the px4 loop's dead time with one new setpoint per tick, with margin.
        slots = max(kinematics.DELAY_SLOTS, math.ceil(2 * kinematics.DEAD_TIME_S * config.physics_hz) + 2)
        self._state = kinematics.KinematicState.at_rest(start, delay_slots=slots)
        errors = config.estimate_errors
        self._estimate = kinematics.estimate_model(
            [r == "px4" if errors is None else errors for r in self.responses])
        self._estimating = bool(self._estimate.enabled.any())
        # One random stream per vehicle (seed, system id): a vehicle's estimate errors do not depend on the others.
        self._noise_rngs = [np.random.default_rng(None if config.seed is None else [config.seed, i + 1
                                                                                    + config.system_id_offset])
                            for i in range(n)]
        self._noise = np.zeros((0, n, 3))
        self._noise_next = 0
        self.vehicles: list[Vehicle] = []
        self.telemetry: list[Telemetry] = []
        self._framers: list[Framer] = []
        self._outboxes: list[Outbox] = []
        self._parsers: list[Parser] = []
        now = self.now_s()
        for i in range(n):
            sysid = config.system_id_offset + i + 1
            self._framers.append(Framer(sysid, 1))
            self._outboxes.append(Outbox())
            self._parsers.append(Parser(config.signing_key))
            send = self._sender(i)
            vehicle = Vehicle(sysid, local_frame(start[i], config.home), send, self._log, config.params,
                              now, config.gps_lock_delay_s, self.responses[i],
                              random.Random(None if config.seed is None else config.seed * 1000 + sysid))
            telemetry = Telemetry(vehicle, config.profile, send, self._framers[i].fields_framer,
                                  self._outboxes[i].add, now)
            vehicle.streams = telemetry
            self.vehicles.append(vehicle)
            self.telemetry.append(telemetry)
        self.link = [LinkFaults() for _ in range(n)]
        self._remote = [("127.0.0.1", config.gcs_base_port + i) for i in range(n)]
        self._transports: list[asyncio.DatagramTransport] = []
        self.shared: links.SharedLink | None = None  # the one link of every vehicle (config.link != "udp")
        self._shared_parser = Parser(config.signing_key, stream=config.link in links.STREAM_KINDS)
        self._signer = Signer(config.signing_key) if config.signing_key is not None else None
        self._reboot_until: list[float | None] = [None] * n
        self._origins_m = np.array([v.frame.origin_common_m for v in self.vehicles])  # (N, 3) local origins
        self._limits_cache: tuple[int, kinematics.Limits] | None = None
        self._truth_log = TruthLog(config.truth_log) if config.truth_log else None
        self._next_truth_log_s = 0.0
        self._lateness_ms: deque[float] = deque(maxlen=20000)
        self._tick_ms: deque[float] = deque(maxlen=20000)
        self.ticks = 0
        self.sent = 0
        self.received = 0
        self._stopping = asyncio.Event()
        for spec in config.faults:
            for v in self.vehicles if spec.system_id == 0 else [self.vehicles[self.index_of(spec.system_id)]]:
                self.inject(v.system_id, spec.fault, **spec.params)

    # ---- time, log --------------------------------------------------------------------------------
    def now_s(self) -> float:
        """Seconds since the emulator started (monotonic)."""
        return time.monotonic() - self._t0

    def _log(self, system_id: int, text: str) -> None:
        t = self.now_s()
        self.events.append((t, system_id, text))
        line = f"[{t:8.3f}] vehicle {system_id}: {text}"
        log.info(line)
        if self._on_event:
            self._on_event(line)

    def index_of(self, system_id: int) -> int:
        """Index of a vehicle by system id; ValueError when there is none."""
        i = system_id - self.config.system_id_offset - 1
        if not 0 <= i < len(self.vehicles):
            raise ValueError(f"no vehicle with system id {system_id}")
        return i

    # ---- network ---------------------------------------------------------------------------------
    async def open(self) -> None:
        """Bind every vehicle's UDP port (127.0.0.1:vehicle_base_port + i); PortInUseError if one is taken."""
        loop = asyncio.get_running_loop()
        if self.config.link != "udp":
            self.shared = links.make(self.config.link, self.config.gcs_base_port, self.config.vehicle_base_port,
                                     self._receive_shared)
            try:
                await self.shared.open()
            except OSError as exc:
                self.shared = None
                if exc.errno == errno.EADDRINUSE:
                    raise PortInUseError(self.config.vehicle_base_port, f"{self.config.link} link") from exc
                raise
            return
        try:
            for i in range(len(self.vehicles)):
                port = self.config.vehicle_base_port + i
                try:
                    transport, _ = await loop.create_datagram_endpoint(
                        lambda i=i: _Endpoint(self, i), local_addr=("127.0.0.1", port))
                except OSError as exc:
                    if exc.errno == errno.EADDRINUSE:
                        raise PortInUseError(port, f"vehicle {self.vehicles[i].system_id}") from exc
                    raise
                self._transports.append(transport)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close sockets and the truth log."""
        for transport in self._transports:
            transport.close()
        self._transports.clear()
        if self.shared is not None:
            self.shared.close()
            self.shared = None
        if self._truth_log:
            self._truth_log.close()
            self._truth_log = None

    def _sender(self, i: int) -> Callable[[mavlink.MAVLink_message], None]:
        """Vehicle i's "send this message" (into its outbox)."""
        frame, add = self._framers[i].frame, self._outboxes[i].add

        def send(msg: mavlink.MAVLink_message) -> None:
            add(frame(msg))

        return send

    def _flush(self, i: int) -> None:
        """Send vehicle i's queued frames, batched into datagrams as PX4 does."""
        for datagram in self._outboxes[i].take():
            self._transmit(i, datagram)

    def _transmit(self, i: int, data: bytes) -> None:
        faults = self.link[i]
        if faults.down or self._reboot_until[i] is not None or not (self._transports or self.shared):
            return
        if faults.loss_down_pct and self._rng.random() * 100 < faults.loss_down_pct:
            return
        self.sent += 1
        delay = self._delay_s(faults)
        if delay > 0:
            asyncio.get_running_loop().call_later(delay, self._sendto, i, data)
        else:
            self._sendto(i, data)

    def _sendto(self, i: int, data: bytes) -> None:
        if self._signer is not None:
            data = self._signer.sign(data)
        if self.shared is not None:
            self.shared.send(data)
        elif self._transports:
            self._transports[i].sendto(data, self._remote[i])

    def _delay_s(self, faults: LinkFaults) -> float:
        if not faults.latency_ms and not faults.jitter_ms:
            return 0.0
        return max(0.0, faults.latency_ms + self._rng.uniform(-faults.jitter_ms, faults.jitter_ms)) / 1000

    def receive(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        """A datagram arrived at vehicle i's port (from a ground station)."""
        self._through_faults(i, self._deliver, i, data, addr)

    def _through_faults(self, i: int, deliver: Callable[..., None], *args: object) -> None:
        """deliver(*args) for vehicle i as its uplink faults allow: dropped while down or lost, else delayed."""
        faults = self.link[i]
        if faults.down or self._reboot_until[i] is not None:
            return
        if faults.loss_up_pct and self._rng.random() * 100 < faults.loss_up_pct:
            return
        delay = self._delay_s(faults)
        if delay > 0:
            asyncio.get_running_loop().call_later(delay, deliver, *args)
        else:
            deliver(*args)

    def _deliver(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        if self._reboot_until[i] is not None:
            return
        self._remote[i] = addr  # like PX4's UDP link: answer whoever talks to us
        try:
            messages = self._parsers[i].parse(data)
        except mavlink.MAVError:
            return
        self._handle(i, messages)

    def _receive_shared(self, data: bytes, _addr: object) -> None:
        """Bytes on the shared link: each message goes to the vehicle it targets (all for target 0)."""
        try:
            messages = self._shared_parser.parse(data)
        except mavlink.MAVError:
            return
        groups: dict[int, list[mavlink.MAVLink_message]] = {}
        everyone = range(len(self.vehicles))
        for msg in messages:
            target = getattr(msg, "target_system", 0)
            index = target - self.config.system_id_offset - 1
            for i in everyone if target == 0 else [index] if 0 <= index < len(self.vehicles) else []:
                groups.setdefault(i, []).append(msg)
        for i, group in groups.items():
            self._through_faults(i, self._handle, i, group)

    def _handle(self, i: int, messages: list[mavlink.MAVLink_message]) -> None:
        if self._reboot_until[i] is not None:
            return
        vehicle, now = self.vehicles[i], self.now_s()
        for msg in messages:
            self.received += 1
            try:
                vehicle.handle(msg, now)
            except Exception as exc:  # a malformed message must not stop the vehicle  # noqa: BLE001
                self._log(vehicle.system_id, f"ignored {msg.get_type()}: {exc!r}")
        self._flush(i)
        if vehicle.reboot_requested:
            self.reboot(vehicle.system_id, 3.0)

    # ---- physics + telemetry tick ------------------------------------------------------------------
    async def run(self) -> None:
        """Tick at physics_hz until stop(); deadline-scheduled, lateness recorded."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.physics_hz
        next_t = loop.time()
        last = self.now_s()
        while not self._stopping.is_set():
            now_loop = loop.time()
            self._lateness_ms.append(max(0.0, now_loop - next_t) * 1000)
            now = self.now_s()
            self.tick(now, min(max(now - last, 1e-4), 5 * period))
            self._tick_ms.append((self.now_s() - now) * 1000)
            last = now
            next_t += period
            if next_t < loop.time() - 5 * period:
                next_t = loop.time()  # we fell far behind: do not try to catch up
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    def stop(self) -> None:
        """Make run() return."""
        self._stopping.set()

    def tick(self, now_s: float, dt_s: float) -> None:
        """One physics step for all vehicles, then telemetry."""
        idle = _IDLE_OUTPUTS
        outs = []
        for i, vehicle in enumerate(self.vehicles):
            out = idle
            if self._reboot_until[i] is None:
                try:
                    out = vehicle.control(now_s)
                except Exception as exc:  # one vehicle's bug must not stop the others  # noqa: BLE001
                    self._log(vehicle.system_id, f"controller error: {exc!r}")
                    out = idle
            outs.append(out)
        vel_cmd = np.array([out.vel_ned_mps for out in outs], dtype=float).reshape(-1, 3)
        yaw_cmd = np.array([out.yaw_rad for out in outs], dtype=float)
        motors = np.array([out.motors_on for out in outs], dtype=bool)
        shaped = np.array([out.shaped for out in outs], dtype=bool)
        state = self._state
        if self._estimating:
            state = kinematics.advance_estimate(state, self._estimate, dt_s, self._white())
        state = kinematics.step(state, kinematics.Command(vel_cmd, yaw_cmd, motors, self._ground_down_m, shaped),
                                self._limits(), dt_s)
        self._state = state
        roll, pitch = kinematics.attitude_rad(state)
        # What the vehicles estimate and report (the truth stays in self._state.pos_ned_m / vel_ned_mps).
        pos_est = state.pos_ned_m + state.pos_err_m if self._estimating else state.pos_ned_m
        vel_est = state.vel_ned_mps + state.vel_err_mps if self._estimating else state.vel_ned_mps
        lat, lon, alt = ned_to_geodetic(pos_est, self.config.home)
        pos_local = pos_est - self._origins_m
        rows = zip(pos_local.tolist(), vel_est.tolist(), lat.tolist(), lon.tolist(), alt.tolist(),
                   roll.tolist(), pitch.tolist(), state.yaw_rad.tolist(), state.on_ground.tolist())
        for i, (vehicle, (p, v, la, lo, al, ro, pi, yaw, ground)) in enumerate(zip(self.vehicles, rows)):
            vehicle.observe(pos_local[i], vel_est[i], yaw, ground, Report(tuple(p), tuple(v), la, lo, al, ro, pi, yaw))
            drain = FLIGHT_DRAIN_PER_S if motors[i] else IDLE_DRAIN_PER_S
            vehicle.battery_remaining = max(0.0, vehicle.battery_remaining - drain * dt_s)
            until = self._reboot_until[i]
            if until is not None:
                if now_s >= until and state.on_ground[i]:
                    self._finish_reboot(i, now_s)
                continue
            self.telemetry[i].tick(now_s)
            self._flush(i)
        self.ticks += 1
        if self._truth_log and now_s >= self._next_truth_log_s:
            self._next_truth_log_s = now_s + 1.0 / self.config.truth_log_hz
            self._truth_log.write(self.truth(now_s))

    def _white(self) -> np.ndarray:
        """This tick's standard normal draws (N, 3), from each vehicle's own stream (drawn in blocks)."""
        if self._noise_next >= len(self._noise):
            block = 256
            self._noise = np.stack([rng.standard_normal((block, 3)) for rng in self._noise_rngs], axis=1)
            self._noise_next = 0
        self._noise_next += 1
        return self._noise[self._noise_next - 1]

    def _limits(self) -> kinematics.Limits:
        """Kinematic limits from every vehicle's PX4 parameters (rebuilt only after a parameter change)."""
        version = sum(v.params_version for v in self.vehicles)
        if self._limits_cache is None or self._limits_cache[0] != version:
            self._limits_cache = (version, kinematics.limits_from_params([v.params for v in self.vehicles],
                                                                         self.responses))
        return self._limits_cache[1]

    # ---- reboot --------------------------------------------------------------------------------------
    def reboot(self, system_id: int, duration_s: float = 3.0) -> None:
        """Reboot a vehicle: silent (motors off) for duration_s, then boots again where it lies."""
        i = self.index_of(system_id)
        vehicle = self.vehicles[i]
        vehicle.reboot_requested = False
        vehicle.armed = False
        vehicle.out = type(vehicle.out)()
        self._reboot_until[i] = self.now_s() + duration_s
        self._log(system_id, f"rebooting ({duration_s:.1f} s silent)")

    def _finish_reboot(self, i: int, now_s: float) -> None:
        self._reboot_until[i] = None
        vehicle = self.vehicles[i]
        vehicle.frame = local_frame(self._state.pos_ned_m[i], self.config.home)
        self._origins_m[i] = vehicle.frame.origin_common_m
        vehicle.reset(now_s, self.config.gps_lock_delay_s)
        self.telemetry[i].restart(now_s)
        self._log(vehicle.system_id, "booted")

    # ---- faults -------------------------------------------------------------------------------------
    def inject(self, system_id: int, fault: str, **params: float | str) -> None:
        """Apply a runtime fault to one vehicle (see FAULTS); ValueError for unknown ones."""
        i = self.index_of(system_id)
        vehicle, link = self.vehicles[i], self.link[i]
        if fault == "packet_loss":
            link.loss_up_pct = float(params.get("up_pct", params.get("pct", 0.0)))
            link.loss_down_pct = float(params.get("down_pct", params.get("pct", 0.0)))
        elif fault == "latency":
            link.latency_ms = float(params.get("latency_ms", 0.0))
            link.jitter_ms = float(params.get("jitter_ms", 0.0))
        elif fault in ("link_down", "link_up"):
            link.down = fault == "link_down"
        elif fault in ("telemetry_freeze", "telemetry_unfreeze"):
            vehicle.faults.telemetry_frozen = fault == "telemetry_freeze"
        elif fault in ("gps_loss", "gps_restore"):
            vehicle.faults.gps_lost = fault == "gps_loss"
        elif fault == "refuse_arming":
            vehicle.faults.arming_refusal = str(params.get("reason", "preflight check failed"))
        elif fault == "allow_arming":
            vehicle.faults.arming_refusal = None
        elif fault == "low_battery":
            vehicle.battery_remaining = float(params.get("remaining", 0.06))
        elif fault == "reboot":
            self.reboot(system_id, float(params.get("duration_s", 3.0)))
            return
        elif fault == "clear":
            self.link[i] = LinkFaults()
            vehicle.faults = type(vehicle.faults)()
        else:
            raise ValueError(f"unknown fault {fault!r}; known: {', '.join(FAULTS)}")
        detail = ", ".join(f"{k}={v}" for k, v in params.items())
        self._log(system_id, f"fault {fault}" + (f" ({detail})" if detail else ""))

    def set_param(self, system_id: int, name: str, value: float) -> None:
        """Set a PX4 parameter of one vehicle, as PARAM_SET would."""
        if name not in px4.PARAMS:
            raise ValueError(f"unknown parameter {name!r}")
        self.vehicles[self.index_of(system_id)].set_param(name, value)

    # ---- truth, statistics ----------------------------------------------------------------------------
    def truth(self, now_s: float | None = None) -> list[VehicleTruth]:
        """Ground truth of every vehicle (common NED frame around the first home)."""
        now = self.now_s() if now_s is None else now_s
        state = self._state
        out = []
        time_s = round(now, 4)
        rows = zip(self.vehicles, self.link, self._reboot_until, state.pos_ned_m.tolist(),
                   state.vel_ned_mps.tolist(), state.yaw_rad.tolist())  # fmt: skip
        for v, link, reboot_until, pos, vel, yaw in rows:
            faults = [name for name, on in (
                ("link_down", link.down), ("packet_loss", bool(link.loss_up_pct or link.loss_down_pct)),
                ("latency", bool(link.latency_ms or link.jitter_ms)), ("gps_loss", v.faults.gps_lost),
                ("telemetry_freeze", v.faults.telemetry_frozen), ("refuse_arming", v.faults.arming_refusal is not None),
                ("rebooting", reboot_until is not None),
                ("low_battery", v.battery_remaining < float(v.params["BAT_LOW_THR"]))) if on]
            out.append(VehicleTruth(
                time_s=time_s, system_id=v.system_id, pos_ned_m=tuple(pos), vel_ned_mps=tuple(vel),
                yaw_deg=math.degrees(yaw), armed=v.armed, mode=v.mode, landed=v.landed,
                battery_remaining=round(v.battery_remaining, 4), gps_ok=v.gps_ok(now),
                setpoints_received=v.setpoints_received, faults=tuple(faults)))
        return out

    def statistics(self) -> dict[str, float]:
        """Tick lateness and duration percentiles (ms), tick and message counts (sent = datagrams)."""
        lateness = np.array(self._lateness_ms) if self._lateness_ms else np.zeros(1)
        tick = np.array(self._tick_ms) if self._tick_ms else np.zeros(1)
        return {
            "vehicles": len(self.vehicles), "ticks": self.ticks, "sent": self.sent, "received": self.received,
            "lateness_p50_ms": float(np.percentile(lateness, 50)), "lateness_p99_ms": float(np.percentile(lateness, 99)),
            "lateness_max_ms": float(lateness.max()), "tick_p50_ms": float(np.percentile(tick, 50)),
            "tick_p99_ms": float(np.percentile(tick, 99)),
            "setpoints_received": sum(v.setpoints_received for v in self.vehicles),
            "unsigned_refused": sum(p.rejected for p in [*self._parsers, self._shared_parser]),
        }

    def reset_statistics(self) -> None:
        """Forget lateness samples (e.g. after warm-up)."""
        self._lateness_ms.clear()
        self._tick_ms.clear()
