"""Command buttons and the formation picker: plain widgets; the app turns their presses into engine calls."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import Button, Input, Label, Select

from groundstation.errors import FormationError
from groundstation.tui.commands import BY_NAME, SHAPES


class CommandBar(Horizontal):
    """A row of compact command buttons with ids ``<scope>-<command>`` (scope: fleet, one, mission)."""

    DEFAULT_CSS = """
    CommandBar { height: 1; width: auto; }
    CommandBar > Label { width: 11; text-style: bold; }
    #mission-bar > Label { width: 9; }
    CommandBar > Button { min-width: 0; width: auto; margin-right: 1; }
    CommandBar > Button.-kill { background: $error-darken-2; }
    """

    def __init__(self, scope: str, label: str, commands: tuple[str, ...]) -> None:
        super().__init__(id=f"{scope}-bar")
        self.scope = scope
        self._label = label
        self._commands = commands

    def compose(self) -> ComposeResult:
        yield Label(self._label, id=f"{self.scope}-label")
        for name in self._commands:
            classes = "-kill" if name == "kill" else ""
            yield Button(BY_NAME[name].label, id=f"{self.scope}-{name}", compact=True, classes=classes)


class FormationPicker(Horizontal):
    """Shape selector, spacing and heading inputs (empty keeps the current value) and an Apply button."""

    DEFAULT_CSS = """
    FormationPicker { height: 1; width: auto; margin-right: 2; }
    FormationPicker > Label { width: 11; text-style: bold; }
    FormationPicker > Select { width: 12; }
    FormationPicker > Input { width: 10; margin-left: 1; }
    FormationPicker > Button { min-width: 0; width: auto; margin-left: 1; }
    """

    def compose(self) -> ComposeResult:
        yield Label("Formation:")
        yield Select([(s, s) for s in SHAPES], value=SHAPES[0], allow_blank=False, compact=True, id="shape")
        yield Input(
            placeholder="spacing",
            type="number",
            compact=True,
            id="spacing",
            tooltip="formation spacing in metres (empty: keep)",
        )
        yield Input(
            placeholder="heading",
            type="number",
            compact=True,
            id="heading",
            tooltip="formation heading in degrees from north (empty: keep)",
        )
        yield Button("Apply", id="formation-set_formation", compact=True)

    def values(self) -> tuple[str, float | None, float | None]:
        """(shape, spacing_m, heading_deg); None where the input is empty."""
        shape = str(self.query_one("#shape", Select).value)
        return shape, _number(self.query_one("#spacing", Input)), _number(self.query_one("#heading", Input))

    def choose(self, shape: str) -> None:
        self.query_one("#shape", Select).value = shape

    def show(self, shape: str, spacing_m: float, heading_deg: float) -> None:
        """Follow the engine's formation: select its shape, show its spacing and heading as placeholders."""
        if shape in SHAPES:
            self.choose(shape)
        self.query_one("#spacing", Input).placeholder = f"{spacing_m:.3g} m"
        self.query_one("#heading", Input).placeholder = f"{heading_deg:.0f}\u00b0"


def _number(field: Input) -> float | None:
    text = field.value.strip()
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise FormationError(f"{field.id}: {text!r} is not a number") from None
