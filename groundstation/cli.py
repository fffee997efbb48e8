"""Command line: ``groundstation <command>``; each command is a thin call into the package.

User mistakes (a bad mission file, an impossible formation) print one clear message per problem on stderr and
exit with status 2, never a traceback.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import click

from groundstation import __version__
from groundstation.errors import GroundStationError, MissionErrors

MISSION = click.argument("mission", type=click.Path(path_type=Path))  # the loader refuses what is not a file


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn the package's own errors into stderr lines and exit status 2."""
    try:
        yield
    except MissionErrors as exc:
        for error in exc.errors:
            click.echo(str(error), err=True)
        sys.exit(2)
    except GroundStationError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="groundstation")
def main() -> None:
    """Ground-control station for a PX4 quadcopter swarm flying in affine formation around obstacles."""


@main.command()
@MISSION
def check(mission: Path) -> None:
    """Validate a mission file; print every problem (file:line: field: ...) or a short OK summary."""
    from groundstation.mission.loader import load_mission, summary_line

    with user_errors():
        click.echo(f"OK {mission}: {summary_line(load_mission(mission))}")


@main.command()
@MISSION
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object (the summary) on stdout.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for states.csv and the PNG plots [default: out/<mission name>].")
@click.option("--no-rotation", is_flag=True, help="Switch the rotational force off (zeta1 = 0) for comparison.")
@click.option("--vehicles", type=click.Choice(["px4", "fast"]), default=None,
              help="Fly the real station in lockstep with the emulator's vehicles (velocity response px4 or fast), "
                   "in virtual time, judged on the emulator's truth; exit 0 only when every step was done.")
@click.option("--seed", type=int, default=0, show_default=True, help="With --vehicles: the emulator's seed.")
@click.option("--packet-loss", type=click.FloatRange(0, 100), default=0.0,
              help="With --vehicles: packet loss on every link, both ways, percent.")
@click.option("--latency-ms", type=click.FloatRange(0), default=0.0,
              help="With --vehicles: latency on every link, both ways, milliseconds.")
def simulate(mission: Path, as_json: bool, out_dir: Path | None, no_rotation: bool, vehicles: str | None,
             seed: int, packet_loss: float, latency_ms: float) -> None:
    """Fly a mission offline with the pure control core (write states.csv and plots, print the metrics), or with
    --vehicles the real station against the emulator's vehicles in lockstep (print the truth-judged figures)."""
    from groundstation.mission.loader import load_mission

    if vehicles is None:
        from groundstation.sim.report import format_summary, simulate_to_files

        with user_errors():
            loaded = load_mission(mission)
            summary = simulate_to_files(loaded, out_dir or Path("out") / loaded.name, rotation=not no_rotation)
        click.echo(json.dumps(summary) if as_json else format_summary(summary))
        return
    if no_rotation or out_dir is not None:
        raise click.UsageError("--no-rotation and --out are for the offline simulation (without --vehicles)")
    from groundstation.sim.lockstep import format_summary as lockstep_summary
    from groundstation.sim.lockstep import run_lockstep

    with user_errors():
        loaded = load_mission(mission, flight=True)
        result = run_lockstep(loaded, seed=seed, response=vehicles, packet_loss_pct=packet_loss,
                              latency_ms=latency_ms)  # fmt: skip
    summary = {"mission": loaded.name, "vehicles": vehicles, **result.summary()}
    click.echo(json.dumps(summary) if as_json else lockstep_summary(summary))
    sys.exit(0 if result.ok else 1)


@main.command()
@MISSION
@click.option("--sim", is_flag=True, help="Start the emulator (python -m sim_stub) for the mission's fleet first.")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object (the summary) on stdout.")
@click.option("--log", "log_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the flight log (JSON lines) here [default: flight-logs/<mission>-<UTC time>.jsonl].")
@click.option("--gcs-base-port", type=click.IntRange(1, 65535), default=None,
              help="Listen for vehicle i on udpin://127.0.0.1:(P + i) instead of the mission's connections.")
@click.option("--sim-truth-log", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="With --sim: the emulator's ground-truth log (CSV, or JSON lines for .jsonl).")
def fly(mission: Path, sim: bool, as_json: bool, log_path: Path | None, gcs_base_port: int | None,
        sim_truth_log: Path | None) -> None:
    """Fly a mission headless: progress on stderr, a summary at the end; exit 0 only when every step was done."""
    from groundstation.engine.flightlog import default_log_path
    from groundstation.headless import run_fly
    from groundstation.mission.loader import load_mission

    with user_errors():
        loaded = load_mission(mission, flight=True)
        code = run_fly(loaded, sim=sim, json_out=as_json, log_path=log_path or default_log_path(loaded.name),
                       gcs_base_port=gcs_base_port, sim_truth_log=sim_truth_log)
    sys.exit(code)


def _recovery_command(name: str, what: str) -> None:
    @main.command(name, help=f"{what} every vehicle of MISSION's fleet in the air that can hear (e.g. after a `fly` "
                             "that failed); exit 1 naming the vehicles that could not.")
    @MISSION
    @click.option("--gcs-base-port", type=click.IntRange(1, 65535), default=None,
                  help="Listen for vehicle i on udpin://127.0.0.1:(P + i) instead of the mission's connections.")
    def command(mission: Path, gcs_base_port: int | None) -> None:
        import asyncio

        from groundstation.headless import recover, with_gcs_ports
        from groundstation.mission.loader import load_mission

        with user_errors():
            loaded = load_mission(mission)
            if gcs_base_port is not None:
                loaded = with_gcs_ports(loaded, gcs_base_port)
            code = asyncio.run(recover(loaded, name, err=sys.stderr))
        sys.exit(code)


_recovery_command("land", "Land")
_recovery_command("hold", "Hold (position hold)")
_recovery_command("rtl", "Return to launch and land")


@main.command()
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the PNGs [default: next to the log, <log name>-plots].")
def plot(log: Path, out_dir: Path | None) -> None:
    """Draw a flight log: trajectories with obstacles and geofence, separation over time, speeds (PNG)."""
    from groundstation.logplot import plot_flight_log

    with user_errors():
        for path in plot_flight_log(log, out_dir or log.with_name(f"{log.stem}-plots")):
            click.echo(str(path))


SOCKET = click.option("--socket", "socket_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                      help="The station's control socket [default: $XDG_RUNTIME_DIR/groundstation.sock].")


@main.command()
@MISSION
@click.option("--sim", is_flag=True, help="Start the emulator (python -m sim_stub) for the mission's fleet first.")
@SOCKET
@click.option("--log", "log_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the flight log (JSON lines) here [default: flight-logs/<mission>-<UTC time>.jsonl].")
@click.option("--exit-when-idle", is_flag=True,
              help="End once no client is attached and nothing is armed for 5 s (as started by `tui MISSION`).")
def serve(mission: Path, sim: bool, socket_path: Path | None, log_path: Path | None, exit_when_idle: bool) -> None:
    """Run the station headless behind a local control socket; `groundstation tui --attach` operates it."""
    from groundstation.engine.flightlog import default_log_path
    from groundstation.mission.loader import load_mission
    from groundstation.server.endpoint import default_socket_path
    from groundstation.server.server import run_serve

    with user_errors():
        loaded = load_mission(mission, flight=True)
        run_serve(loaded, socket_path or default_socket_path(), sim=sim,
                  log_path=log_path or default_log_path(loaded.name), exit_when_idle=exit_when_idle)  # fmt: skip


@main.command()
@click.argument("mission", type=click.Path(dir_okay=False, path_type=Path), required=False)
@click.option("--sim", is_flag=True, help="Start the emulator (python -m sim_stub) for the mission's fleet first.")
@click.option("--attach", is_flag=True, help="Attach to a running station (`groundstation serve`) instead.")
@SOCKET
@click.option("--log", "log_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the flight log (JSON lines) here [default: flight-logs/<mission>-<UTC time>.jsonl].")
def tui(mission: Path | None, sim: bool, attach: bool, socket_path: Path | None, log_path: Path | None) -> None:
    """Operator TUI: start a station for MISSION (default missions/demo.yaml) and attach, or --attach to a
    running one; ? shows the keys. Quitting leaves the station keeping the vehicles safe."""
    from groundstation.engine.flightlog import default_log_path
    from groundstation.mission.loader import load_mission
    from groundstation.server.endpoint import default_socket_path
    from groundstation.tui.run import run_tui

    if attach and (mission is not None or sim or log_path is not None):
        raise click.UsageError("--attach takes no MISSION, --sim or --log: the running station has them")
    with user_errors():
        path = socket_path or default_socket_path()
        if attach:
            run_tui(None, path)
            return
        mission = mission or Path("missions/demo.yaml")
        loaded = load_mission(mission, flight=True)  # a bad file is reported here, before any process starts
        run_tui(mission, path, sim=sim, log_path=log_path or default_log_path(loaded.name))
