"""The operator TUI: a view over the engine (a station process, through ``groundstation.server.client``). It
reads ``snapshot()`` at a human rate and sends commands.

No control logic lives here: whether a command applies now comes from ``Station.check()``; the engine does it.
"""

from __future__ import annotations

from collections.abc import Awaitable

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, DataTable, Footer, Input, Label

from groundstation.engine.commands import Command
from groundstation.engine.state import StationSnapshot
from groundstation.errors import GroundStationError
from groundstation.tui.commands import (
    BY_NAME,
    COMMANDS,
    FLEET_BUTTONS,
    MISSION_BUTTONS,
    SHAPES,
    VEHICLE_BUTTONS,
    CommandSpec,
    StationView,
)
from groundstation.tui.controls import CommandBar, FormationPicker
from groundstation.tui.fleet import FleetTable
from groundstation.tui.map import MapView
from groundstation.tui.screens import ConfirmScreen, HelpScreen
from groundstation.tui.status import EventLog, StatusBar, status_text

REFRESH_HZ = 5.0  # screen refresh rate; the control loop runs on its own, much faster


def _bindings() -> list[Binding]:
    shown = {Command.CONNECT, Command.ARM, Command.TAKEOFF, Command.FORMATION_START, Command.HOLD, Command.LAND,
             Command.RTL, Command.KILL}
    out: list[Binding] = []
    for c in COMMANDS:
        if c.command is Command.MISSION_RESUME:  # same key as pause: "p" toggles
            continue
        out.append(Binding(c.key, f"command('{c.name}')", c.label, show=c.command in shown))
        if c.per_vehicle:
            keys = f"{c.key.upper()},shift+{c.key}"
            out.append(Binding(keys, f"command('{c.name}', True)", f"{c.label} selected", show=False))
    for i, shape in enumerate(SHAPES, start=1):
        out.append(Binding(str(i), f"formation('{shape}')", shape, show=False))
    out += [Binding("question_mark,f1", "help", "Help"), Binding("q", "quit", "Quit")]
    return out


class GroundStationApp(App[None]):
    """Fleet table, map, formation picker, command buttons, event log and status bar over one engine."""

    TITLE = "groundstation"
    CSS = """
    #controls { height: auto; }
    #row-c { height: 1; }
    #middle { height: 1fr; }
    #map { width: 1fr; min-width: 30; }
    #log { width: 46; }
    """
    BINDINGS = _bindings()

    def __init__(self, station: StationView, *, refresh_hz: float = REFRESH_HZ) -> None:
        super().__init__()
        self.station = station
        self._refresh_hz = refresh_hz
        self._snap: StationSnapshot | None = None
        self._formation: tuple[str, float, float] | None = None
        self._message: Text = Text("press ? for help", style="dim")

    def compose(self) -> ComposeResult:
        yield FleetTable(id="fleet")
        with Vertical(id="controls"):
            yield CommandBar("fleet", "All:", FLEET_BUTTONS)
            yield CommandBar("one", "Vehicle:", VEHICLE_BUTTONS)
            with Horizontal(id="row-c"):
                yield FormationPicker(id="formation")
                yield CommandBar("mission", "Mission:", MISSION_BUTTONS)
        with Horizontal(id="middle"):
            yield MapView(id="map")
            yield EventLog(id="log")
        yield StatusBar(id="status")
        yield Footer(compact=True)

    def on_mount(self) -> None:
        # Kept so that refreshes keep working while a modal screen is on top.
        self._fleet = self.query_one(FleetTable)
        self._map = self.query_one(MapView)
        self._log = self.query_one(EventLog)
        self._status = self.query_one(StatusBar)
        self._picker = self.query_one(FormationPicker)
        self._one_label = self.query_one("#one-label", Label)
        self._buttons = list(self.query(Button).results())
        self.refresh_view()
        self.set_interval(1 / self._refresh_hz, self.refresh_view)

    # -- snapshots down ---------------------------------------------------------------------------------------

    def refresh_view(self) -> None:
        """Render the latest snapshot and each command's availability (cheap when nothing changed)."""
        try:
            snap = self.station.snapshot()
        except Exception as exc:  # noqa: BLE001 - keep the last picture and say why it is not updated
            self._message = Text(f"no new snapshot: {exc!r}", style="bold red")
            snap = self._snap
            if snap is None:
                return
        if snap is not self._snap:
            self._snap = snap
            self._fleet.show(snap)
            self._map.show(snap, self.selected_id)
            self._log.show(snap)
            formation = (snap.formation, snap.spacing_m, snap.heading_deg)
            if formation != self._formation:  # only on a change, so the operator's own pick stays until then
                self._formation = formation
                self._picker.show(*formation)
        self._refresh_buttons()
        self._status.show(status_text(snap, self._message))

    def _refresh_buttons(self) -> None:
        selected = self.selected_id
        label = "Vehicle:" if selected is None else f"Vehicle {selected}:"
        if str(self._one_label.content) != label:
            self._one_label.update(label, layout=False)
        for button in self._buttons:
            scope, _, name = (button.id or "").partition("-")
            if scope not in ("fleet", "one", "mission", "formation"):
                continue
            reason = self._reason(name, selected if scope == "one" else None)
            button.disabled = reason is not None
            spec = BY_NAME.get(name)
            tooltip = reason or (spec.help if spec else "apply the formation in the boxes")
            if button.tooltip != tooltip:
                button.tooltip = tooltip

    def _reason(self, command: Command | str, system_id: int | None = None) -> str | None:
        """``Station.check``: None when ``command`` applies now, else why not."""
        try:
            return self.station.check(command, system_id)
        except Exception as exc:  # noqa: BLE001 - an engine bug must not take the operator's screen down
            return f"cannot tell ({exc!r})"

    @property
    def selected_id(self) -> int | None:
        """System id of the vehicle highlighted in the fleet table."""
        return self._fleet.selected_id

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        self._refresh_buttons()
        if self._snap is not None:
            self._map.show(self._snap, self.selected_id)

    # -- commands up --------------------------------------------------------------------------------------------

    def _say(self, text: str, style: str = "") -> None:
        self._message = Text(text, style=style)
        if self._snap is not None:
            self._status.show(status_text(self._snap, self._message))

    def _refuse(self, what: str, reason: str) -> None:
        self._say(f"{what}: {reason}", "bold red")
        self._log.note(Text(f"{'':8}{'tui':<10}{what} not sent: {reason}", style="red"))

    def _target(self, system_id: int | None) -> str:
        return "all" if system_id is None else f"vehicle {system_id}"

    def action_command(self, name: str, selected: bool = False) -> None:
        """Key or button for command ``name``, for the whole fleet or the selected vehicle."""
        spec = BY_NAME[name]
        if name == Command.MISSION_PAUSE and self._reason(Command.MISSION_RESUME) is None:
            spec = BY_NAME[Command.MISSION_RESUME]
        system_id = self.selected_id if selected else None
        if selected and system_id is None:
            self._refuse(spec.label, "no vehicle selected")
            return
        reason = self._reason(spec.name, system_id)
        if reason is not None:
            self._refuse(f"{spec.label} {self._target(system_id)}", reason)
            return
        if spec.command is Command.KILL:
            self._confirm_kill(spec, system_id)
        else:
            self._send(f"{spec.label} {self._target(system_id)}", spec.coroutine(self.station, system_id))

    def _confirm_kill(self, spec: CommandSpec, system_id: int | None) -> None:
        who = "ALL VEHICLES" if system_id is None else f"VEHICLE {system_id}"
        screen = ConfirmScreen(
            f"KILL {who}?",
            "The motors stop at once and airborne vehicles fall.",
            confirm_key="y",
            confirm_label="Kill",
        )

        def done(confirmed: bool | None) -> None:
            if confirmed:
                self._send(f"Kill {self._target(system_id)}", spec.coroutine(self.station, system_id))
            else:
                self._say("kill cancelled", "yellow")

        self.push_screen(screen, done)

    def _send(self, what: str, call: Awaitable[None]) -> None:
        """Run one engine call in the background; its outcome goes to the status line (the engine logs it)."""
        self._say(f"{what}...", "cyan")

        async def run() -> None:
            try:
                await call
            except GroundStationError as exc:
                self._say(f"{what}: {getattr(exc, 'reason', exc)}", "bold red")
            except Exception as exc:  # noqa: BLE001 - a failed command must never take the operator's screen down
                self._say(f"{what}: unexpected error {exc!r}", "bold red")
            else:
                self._say(f"{what}: done", "green")

        self.run_worker(run(), group="commands")

    def action_formation(self, shape: str) -> None:
        """Keys 1-3: pick a shape and apply it with the spacing/heading boxes."""
        self._picker.choose(shape)
        self._apply_formation(shape)

    def _apply_formation(self, shape: str | None = None) -> None:
        reason = self._reason(Command.SET_FORMATION)
        if reason is not None:
            self._refuse("formation", reason)
            return
        try:
            chosen, spacing_m, heading_deg = self._picker.values()
        except GroundStationError as exc:
            self._refuse("formation", str(exc))
            return
        shape = shape or chosen
        self._send(
            f"formation {shape}",
            self.station.set_formation(shape, spacing_m=spacing_m, heading_deg=heading_deg),
        )

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Enter in the spacing or heading box applies the formation."""
        self._apply_formation()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        scope, _, name = (event.button.id or "").partition("-")
        if scope == "formation":
            self._apply_formation()
        elif scope in ("fleet", "mission"):
            self.action_command(name)
        elif scope == "one":
            self.action_command(name, selected=True)

    # -- screens ------------------------------------------------------------------------------------------------

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    async def action_quit(self) -> None:
        """Quit; while any vehicle is airborne, ask first and leave them holding."""
        snap = self._snap  # the last picture (the station may be gone: quitting must still work)
        if snap is None or not any(v.in_air for v in snap.vehicles):
            self.exit()
            return
        screen = ConfirmScreen(
            "Vehicles are airborne. Quit?",
            "Every vehicle is switched to HOLD first and stays where it is.",
            confirm_key="y",
            confirm_label="Quit",
        )

        async def done(confirmed: bool | None) -> None:
            if not confirmed:
                return
            if self._reason(Command.HOLD) is None:
                try:
                    await self.station.hold()
                except GroundStationError as exc:
                    self._say(f"hold before quitting: {exc}", "bold red")
            self.exit()

        self.push_screen(screen, done)
