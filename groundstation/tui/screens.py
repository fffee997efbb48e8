"""Modal screens: confirmation (kill, quitting while airborne) and help."""

from __future__ import annotations

from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Static

from groundstation.tui.commands import COMMANDS, SHAPES


class ConfirmScreen(ModalScreen[bool]):
    """Asks for one specific key (or the confirm button); any other key, Escape or Cancel says no."""

    DEFAULT_CSS = """
    ConfirmScreen { align: center middle; }
    ConfirmScreen > Vertical { width: 64; height: auto; border: thick $error; background: $surface; padding: 1 2; }
    ConfirmScreen Horizontal { height: auto; align-horizontal: center; margin-top: 1; }
    ConfirmScreen Button { margin: 0 2; }
    """

    def __init__(
        self, title: str, message: str, *, confirm_key: str = "y", confirm_label: str = "Yes"
    ) -> None:
        super().__init__()
        self._title = title
        self._message = message
        self.confirm_key = confirm_key
        self._confirm_label = confirm_label

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(Text(self._title, style="bold red"))
            yield Static(self._message)
            yield Static(
                Text(f"Press {self.confirm_key.upper()} to confirm, any other key cancels.", style="bold")
            )
            with Horizontal():
                yield Button(
                    f"{self._confirm_label} ({self.confirm_key.upper()})", variant="error", id="confirm"
                )
                yield Button("Cancel (Esc)", id="cancel")

    def on_key(self, event: events.Key) -> None:
        event.stop()
        event.prevent_default()
        self.dismiss(event.key == self.confirm_key)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        event.stop()
        self.dismiss(event.button.id == "confirm")


def help_text() -> Text:
    """Every key the TUI understands, generated from the command table."""
    out = Text()
    out.append("Commands (lower-case key: whole fleet; upper-case: selected vehicle)\n", style="bold")
    seen: set[str] = set()
    for c in COMMANDS:
        if c.key in seen:
            continue
        seen.add(c.key)
        keys = f"{c.key} / {c.key.upper()}" if c.per_vehicle else c.key
        out.append(f"  {keys:<8}", style="bold cyan")
        out.append(f"{c.help}\n")
    out.append("\nFormation\n", style="bold")
    out.append(f"  {'1 2 3':<8}", style="bold cyan")
    out.append(f"{' / '.join(SHAPES)}, with the spacing and heading typed in the boxes (empty = keep)\n")
    out.append("\nOther\n", style="bold")
    for key, text in (
        ("up/down", "select a vehicle in the fleet table"),
        ("tab", "move between table, inputs and buttons"),
        ("? / F1", "this help"),
        ("q", "quit (asks first while vehicles are airborne; they are left holding)"),
    ):
        out.append(f"  {key:<8}", style="bold cyan")
        out.append(f"{text}\n")
    out.append(
        "\nA command that does not apply now is disabled; hover it or press its key to see why.", style="dim"
    )
    return out


class HelpScreen(ModalScreen[None]):
    """Key reference; any key closes it."""

    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > Static { width: 86; height: auto; max-height: 100%; border: round $primary;
                          background: $surface; padding: 0 1; }
    """

    def compose(self) -> ComposeResult:
        panel = Static(help_text())
        panel.border_title = "Help - any key closes"
        yield panel

    def on_key(self, event: events.Key) -> None:
        event.stop()
        self.dismiss(None)

    def on_click(self) -> None:
        self.dismiss(None)
