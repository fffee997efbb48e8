"""`sim-stub` / `python -m sim_stub`: emulate N PX4 quadcopters on PX4 SITL's multi-vehicle UDP convention."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from sim_stub import links, px4
from sim_stub.api import exit_with_parent
from sim_stub.control import serve
from sim_stub.geo import Geodetic
from sim_stub.kinematics import DEFAULT_RESPONSE, RESPONSES
from sim_stub.swarm import FAULTS, FaultSpec, PortInUseError, SwarmConfig, SwarmEngine

T = TypeVar("T")
MAX_OFFSET_M = 100_000.0
"""Largest layout offset or spacing, metres."""


class Finite(click.FloatRange):
    """A float option within a range that is also finite (click's FloatRange lets NaN through)."""

    name = "finite float range"

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> float:
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


def _number(text: str, low: float = -math.inf, high: float = math.inf) -> float:
    """A finite number within [low, high]; ValueError otherwise."""
    number = float(text)
    if not (math.isfinite(number) and low <= number <= high):
        raise ValueError(text)
    return number


def _home(value: str) -> Geodetic:
    try:
        lat, lon, alt = value.split(",")
        return Geodetic(_number(lat, -90, 90), _number(lon, -180, 180), _number(alt, -500, 9000))
    except ValueError:
        raise click.BadParameter("expected LAT,LON,ALT (degrees within +-90, +-180, metres AMSL from -500 to "
                                 "9000)") from None


def _layout(value: str, count: int) -> tuple[list[tuple[float, float]] | None, float]:
    """'line:SPACING' or 'N,E;N,E;...' (metres north/east of the first home)."""
    try:
        if value.startswith("line:"):
            return None, _number(value[5:], 0, MAX_OFFSET_M)
        points = [tuple(_number(c, -MAX_OFFSET_M, MAX_OFFSET_M) for c in p.split(","))
                  for p in value.split(";") if p.strip()]
    except ValueError:
        raise click.BadParameter(f"expected line:SPACING or N,E;N,E;... in metres (finite, within "
                                 f"{MAX_OFFSET_M:g})") from None
    if len(points) != count or any(len(p) != 2 for p in points):
        raise click.BadParameter(f"expected {count} north,east pairs separated by ';'")
    return [(p[0], p[1]) for p in points], 0.0


def _ground_alt(value: str | None, count: int) -> list[float] | None:
    """'UP,UP,...': each vehicle's ground altitude above the first home, metres."""
    if value is None:
        return None
    try:
        ups = [_number(x, -1000.0, 1000.0) for x in value.split(",")]
    except ValueError:
        raise click.BadParameter("expected UP,UP,... in metres (finite, within +-1000 m)",
                                 param_hint="--ground-alt") from None
    if len(ups) != count:
        raise click.BadParameter(f"expected {count} altitudes, got {len(ups)}", param_hint="--ground-alt")
    return ups


def _param(value: str) -> tuple[str, float]:
    name, _, raw = value.partition("=")
    if name not in px4.PARAMS:
        raise click.BadParameter(f"unknown parameter {name!r}; known: {', '.join(px4.PARAM_NAMES)}")
    try:
        return name, _number(raw)
    except ValueError:
        raise click.BadParameter(f"{name}: expected a finite number after '='") from None


def _response(value: str) -> str | dict[int, str]:
    """'px4' / 'fast' for every vehicle, or 'SYSID=RESPONSE,...' per vehicle, optionally after one for the others
    (e.g. 'fast,3=px4')."""
    spec: dict[int, str] = {}
    for item in (part.strip() for part in value.split(",")):
        sysid, _, name = item.rpartition("=")
        if name not in RESPONSES:
            raise click.BadParameter(f"expected {'|'.join(RESPONSES)} or SYSID=RESPONSE,... (got {item!r})")
        try:
            key = int(sysid) if sysid else 0
        except ValueError:
            raise click.BadParameter(f"{sysid!r} is not a system id") from None
        if key in spec:
            raise click.BadParameter(f"response given twice for {'the other vehicles' if key == 0 else key}")
        spec[key] = name
    return spec[0] if list(spec) == [0] else spec


def _signing_key(path: str | None) -> bytes | None:
    """32 bytes from --signing-key-file (64 hex digits) or the SIM_STUB_SIGNING_KEY environment variable."""
    text = os.environ.get("SIM_STUB_SIGNING_KEY")
    if path is not None:
        try:
            text = Path(path).read_text(encoding="ascii", errors="replace")
        except OSError as exc:
            raise click.BadParameter(f"cannot read it: {exc.strerror}", param_hint="--signing-key-file") from None
    if text is None:
        return None
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        key = b""
    if len(key) != 32:
        raise click.BadParameter("expected 64 hexadecimal digits (a 32-byte key)",
                                 param_hint="--signing-key-file or SIM_STUB_SIGNING_KEY")
    return key


def _fault(value: str) -> FaultSpec:
    """'SYSID|all:NAME[:key=value,...]'."""
    parts = value.split(":", 2)
    if len(parts) < 2 or parts[1] not in FAULTS:
        raise click.BadParameter(f"expected SYSID|all:NAME[:key=value,...] with NAME one of {', '.join(FAULTS)}")
    try:
        system_id = 0 if parts[0] == "all" else int(parts[0])
        params: dict[str, float | str] = {}
        for item in parts[2].split(",") if len(parts) == 3 else []:
            key, _, raw = item.partition("=")
            try:
                params[key] = float(raw)
            except ValueError:
                params[key] = raw
            if isinstance(params[key], float) and not math.isfinite(params[key]):
                raise click.BadParameter(f"{key}: {raw!r} is not a finite number")
    except ValueError:
        raise click.BadParameter("system id must be a number or 'all'") from None
    return FaultSpec(system_id, parts[1], params)


def _hinted(option: str, parse: Callable[..., T], *args: Any) -> T:
    """``parse(*args)`` with its BadParameter naming ``option``."""
    try:
        return parse(*args)
    except click.BadParameter as exc:
        exc.param_hint = option
        raise


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--vehicles", "-n", default=4, show_default=True, type=click.IntRange(1, 250))
@click.option("--gcs-base-port", default=14540, show_default=True, type=click.IntRange(1, 65535),
              help="vehicle i sends to 127.0.0.1:(this + i)")
@click.option("--vehicle-base-port", default=14580, show_default=True, type=click.IntRange(1, 65535),
              help="vehicle i sends from 127.0.0.1:(this + i)")
@click.option("--sysid-offset", default=0, show_default=True, type=click.IntRange(0, 249),
              help="vehicle i gets system id offset + i + 1")
@click.option("--home", default="47.397742,8.545594,488.0", show_default=True, help="first home LAT,LON,ALT")
@click.option("--layout", default="line:3", show_default=True,
              help="start positions: line:SPACING (metres east) or N,E;N,E;... per vehicle")
@click.option("--ground-alt", default=None,
              help="ground (home) altitude of each vehicle above the first home, metres: UP,UP,... (default: 0)")
@click.option("--rates", type=click.Choice(["px4", "light"]), default="px4", show_default=True,
              help="telemetry profile: px4 (position 50 Hz) or light (10 Hz)")
@click.option("--response", default=DEFAULT_RESPONSE, show_default=True, envvar="SIM_STUB_RESPONSE",
              help="velocity response: px4 (PX4's controller on the SIH quadcopter, as measured) or fast (a 0.25 s "
                   "lag); per vehicle: SYSID=RESPONSE,... after an optional one for the others, e.g. fast,3=px4 "
                   "(env SIM_STUB_RESPONSE)")
@click.option("--estimate-errors/--no-estimate-errors", default=None,
              help="EKF-like velocity/position errors in what vehicles report and fly on (default: on for px4)")
@click.option("--physics-hz", default=100.0, show_default=True, type=Finite(10, 1000))
@click.option("--gps-delay", default=0.0, show_default=True, type=Finite(0), help="s until GPS lock")
@click.option("--param", "params", multiple=True, help="PX4 parameter NAME=VALUE (repeatable)")
@click.option("--fault", "faults", multiple=True, help="SYSID|all:NAME[:key=value,...] (repeatable)")
@click.option("--loss-up", default=0.0, type=Finite(0, 100), help="% of GCS->vehicle packets dropped")
@click.option("--loss-down", default=0.0, type=Finite(0, 100), help="% of vehicle->GCS packets dropped")
@click.option("--latency-ms", default=0.0, type=Finite(0), help="added one-way latency")
@click.option("--jitter-ms", default=0.0, type=Finite(0), help="uniform +- jitter on the latency")
@click.option("--truth-log", type=click.Path(dir_okay=False, writable=True), help="CSV (or .jsonl) truth log")
@click.option("--truth-log-hz", default=10.0, show_default=True, type=Finite(1, 100),
              help="truth rows per second per vehicle (the file is flushed at least every second)")
@click.option("--control-port", type=click.IntRange(0, 65535), default=None,
              help="JSON-lines control channel on 127.0.0.1 (0 = any free port; printed)")
@click.option("--seed", type=int, default=None, help="random seed for packet loss/jitter and estimate errors")
@click.option("--link", type=click.Choice(links.KINDS), default="udp", show_default=True,
              help="udp: a port per vehicle; udp-shared: every vehicle on --vehicle-base-port; tcp-server: listen "
                   "on --vehicle-base-port; tcp-client: connect to --gcs-base-port; pty: a pseudo-terminal (printed)")
@click.option("--signing-key-file", type=click.Path(dir_okay=False),
              help="MAVLink 2 signing key (64 hex digits; or env SIM_STUB_SIGNING_KEY): sign everything, refuse "
                   "unsigned frames")
@click.option("--quiet", "-q", is_flag=True, help="do not print the event log to stderr")
@click.option("--parent-pid", type=int, default=None,
              help="exit (SIGTERM) when this process, the one starting the emulator, dies (Linux)")
def main(vehicles: int, gcs_base_port: int, vehicle_base_port: int, sysid_offset: int, home: str, layout: str,
         ground_alt: str | None, rates: str, response: str, estimate_errors: bool | None, physics_hz: float, gps_delay: float,
         params: tuple[str, ...], faults: tuple[str, ...],
         loss_up: float, loss_down: float, latency_ms: float, jitter_ms: float, truth_log: str | None,
         truth_log_hz: float, control_port: int | None, seed: int | None, link: str, signing_key_file: str | None,
         quiet: bool, parent_pid: int | None) -> None:
    """Emulate VEHICLES PX4 quadcopters that MAVSDK and QGroundControl accept as PX4."""
    if parent_pid is not None:
        exit_with_parent(parent_pid)
    if sysid_offset + vehicles > 250:
        raise click.BadParameter("system ids must stay within 1..250", param_hint="--sysid-offset")
    layout_ne, spacing = _hinted("--layout", _layout, layout, vehicles)
    ground = _ground_alt(ground_alt, vehicles)
    specs = [_hinted("--fault", _fault, f) for f in faults]
    if loss_up or loss_down:
        specs.append(FaultSpec(0, "packet_loss", {"up_pct": loss_up, "down_pct": loss_down}))
    if latency_ms or jitter_ms:
        specs.append(FaultSpec(0, "latency", {"latency_ms": latency_ms, "jitter_ms": jitter_ms}))
    config = SwarmConfig(
        count=vehicles, gcs_base_port=gcs_base_port, vehicle_base_port=vehicle_base_port,
        system_id_offset=sysid_offset, home=_hinted("--home", _home, home), layout_ne_m=layout_ne,
        line_spacing_m=spacing, ground_alt_m=ground, profile=rates, physics_hz=physics_hz,
        gps_lock_delay_s=gps_delay, params=dict(_hinted("--param", _param, p) for p in params), faults=specs,
        truth_log=truth_log, truth_log_hz=truth_log_hz, seed=seed, response=_hinted("--response", _response, response),
        estimate_errors=estimate_errors, link=link, signing_key=_signing_key(signing_key_file))
    on_event = None if quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        engine = SwarmEngine(config, on_event)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    try:
        asyncio.run(_serve(engine, control_port))
    except PortInUseError as exc:
        click.echo(f"sim-stub: UDP/TCP {exc.strerror}; pick free ports (--vehicle-base-port/--control-port)",
                   err=True)
        sys.exit(2)


async def _serve(engine: SwarmEngine, control_port: int | None) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, engine.stop)
    await engine.open()
    server = None
    try:
        if control_port is not None:
            try:
                server = await serve(engine, control_port)
            except OSError as exc:
                raise PortInUseError(control_port, "control") from exc
        cfg = engine.config
        for i, v in enumerate(engine.vehicles):
            where = (engine.shared.path if engine.shared is not None else
                     f"udp 127.0.0.1:{cfg.vehicle_base_port + i} -> 127.0.0.1:{cfg.gcs_base_port + i}")
            print(f"vehicle {i} ready: system id {v.system_id}, {where}", flush=True)
        if server is not None:
            print(f"control 127.0.0.1:{server.sockets[0].getsockname()[1]}", flush=True)
        await engine.run()
    finally:
        if server is not None:
            server.close()
        engine.close()


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
