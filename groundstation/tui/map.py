"""Live top-down map of the common NED frame (north up, east right), auto-scaled to everything it shows."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable

from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

from groundstation.engine.state import LinkStatus, Role, StationSnapshot, VehicleSnapshot
from groundstation.tui.canvas import BrailleCanvas

MIN_SPAN_M = 10.0  # the map never zooms in further than this (metres across)
MARGIN = 1.15  # room around the outermost thing drawn

STYLE_FENCE = Style(color="bright_black")
STYLE_PATH = Style(color="blue")
STYLE_INFLUENCE = Style(color="dark_orange")
STYLE_COLLISION = Style(color="red")
STYLE_SLOT = Style(color="green")
STYLE_ROLE = {Role.LEADER: Style(color="yellow", bold=True), Role.FOLLOWER: Style(color="cyan", bold=True)}
STYLE_LOST = Style(color="red", bold=True, reverse=True)
STYLE_SELECTED = Style(underline=True)  # the vehicle the per-vehicle commands target


def _extent_points(snap: StationSnapshot) -> Iterable[tuple[float, float]]:
    """(north, east) points, in metres, that must be visible."""
    for v in snap.vehicles:
        if v.pos_ned_m is not None:
            yield v.pos_ned_m[0], v.pos_ned_m[1]
    yield from snap.slots_ned_m
    yield from snap.leader_path_ned_m
    yield from snap.geofence_ned_m
    for o in snap.obstacles:
        r = max(o.influence_radius_m, o.collision_radius_m)
        yield o.north_m - r, o.east_m - r
        yield o.north_m + r, o.east_m + r
    if snap.geofence_radius_m is not None:
        yield -snap.geofence_radius_m, -snap.geofence_radius_m
        yield snap.geofence_radius_m, snap.geofence_radius_m


class MapProjection:
    """Maps (north, east) metres to canvas dots, centred on the given points and scaled to fit them all."""

    def __init__(self, points: list[tuple[float, float]], width_dots: int, height_dots: int) -> None:
        norths = [p[0] for p in points] or [0.0]
        easts = [p[1] for p in points] or [0.0]
        self.centre_n = (max(norths) + min(norths)) / 2
        self.centre_e = (max(easts) + min(easts)) / 2
        span_n = max(max(norths) - min(norths), MIN_SPAN_M) * MARGIN
        span_e = max(max(easts) - min(easts), MIN_SPAN_M) * MARGIN
        self.metres_per_dot = max(span_n / max(height_dots, 1), span_e / max(width_dots, 1))
        self._half_w = width_dots / 2
        self._half_h = height_dots / 2

    def __call__(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(x, y) dots of a point."""
        return (
            self._half_w + (east_m - self.centre_e) / self.metres_per_dot,
            self._half_h - (north_m - self.centre_n) / self.metres_per_dot,
        )

    def dots(self, metres: float) -> float:
        return metres / self.metres_per_dot


def _vehicle_style(v: VehicleSnapshot) -> Style:
    return STYLE_LOST if v.link is LinkStatus.LOST else STYLE_ROLE[v.role]


def _polyline(
    canvas: BrailleCanvas, pts: list[tuple[float, float]], style: Style, *, closed: bool, every: int
) -> None:
    ring = pts + pts[:1] if closed and len(pts) > 2 else pts
    for (x0, y0), (x1, y1) in itertools.pairwise(ring):
        canvas.line(x0, y0, x1, y1, style, every=every)


def draw_map(
    snap: StationSnapshot, cols: int, rows: int, selected_id: int | None = None
) -> tuple[BrailleCanvas, float]:
    """Draw ``snap`` on a ``cols`` x ``rows`` cell canvas; returns the canvas and the metres per cell column."""
    canvas = BrailleCanvas(cols, rows)
    proj = MapProjection(list(_extent_points(snap)), canvas.width_dots, canvas.height_dots)
    fence = [proj(n, e) for n, e in snap.geofence_ned_m]
    _polyline(canvas, fence, STYLE_FENCE, closed=True, every=2)
    if snap.geofence_radius_m is not None:
        canvas.circle(*proj(0.0, 0.0), proj.dots(snap.geofence_radius_m), STYLE_FENCE, every=2)
    _polyline(canvas, [proj(n, e) for n, e in snap.leader_path_ned_m], STYLE_PATH, closed=False, every=2)
    for o in snap.obstacles:
        centre = proj(o.north_m, o.east_m)
        canvas.circle(*centre, proj.dots(o.influence_radius_m), STYLE_INFLUENCE, every=2)
        canvas.circle(*centre, proj.dots(o.collision_radius_m), STYLE_COLLISION, filled=True)
    for n, e in snap.slots_ned_m:
        canvas.text(*proj(n, e), "+", STYLE_SLOT)
    for v in snap.vehicles:
        if v.pos_ned_m is not None:
            style = _vehicle_style(v) + (STYLE_SELECTED if v.system_id == selected_id else Style())
            canvas.text(*proj(v.pos_ned_m[0], v.pos_ned_m[1]), str(v.system_id), style)
    return canvas, 2 * proj.metres_per_dot


def _fmt_scale(metres_per_col: float) -> str:
    digits = max(0, 1 - math.floor(math.log10(metres_per_col))) if metres_per_col > 0 else 1
    return f"1 col = {metres_per_col:.{min(digits, 3)}f} m"


class MapView(Widget):
    """Top-down map widget; call :meth:`show` with each new snapshot. Renders line by line (no layout work)."""

    DEFAULT_CSS = """
    MapView { border: round $primary; border-title-align: left; border-subtitle-align: right; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self._snap: StationSnapshot | None = None
        self._selected_id: int | None = None
        self._strips: list[Strip] = [Strip([Segment("no positions yet", Style(dim=True))])]
        self.border_title = "Map  N\u2191"

    def show(self, snap: StationSnapshot, selected_id: int | None = None) -> None:
        self._snap = snap
        self._selected_id = selected_id
        self._redraw()

    def on_resize(self) -> None:
        self._redraw()

    def _redraw(self) -> None:
        if self._snap is None or next(iter(_extent_points(self._snap)), None) is None:
            return
        canvas, metres_per_col = draw_map(
            self._snap, self.content_size.width, self.content_size.height, self._selected_id
        )
        base = self.rich_style
        self._strips = [
            Strip([Segment(text, base + style if style else base) for text, style in runs])
            for runs in canvas.runs()
        ]
        self.border_subtitle = f"{_fmt_scale(metres_per_col)}  [green]+[/] slot  [red]\u25cf[/] obstacle"
        self.refresh()

    def render_line(self, y: int) -> Strip:
        return self._strips[y] if y < len(self._strips) else Strip.blank(self.content_size.width)
