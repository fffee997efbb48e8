"""A small braille canvas: lines and circles at 2 x 4 dots per cell, text markers on top; rows of styled runs.

Braille dots are square on a usual terminal (a cell is about twice as tall as it is wide), so one scale serves
both axes. Coordinates are dots: ``x`` grows to the right, ``y`` grows downwards; dots outside are dropped.
"""

from __future__ import annotations

import math

from rich.style import Style

# Bit of each dot inside a braille cell, indexed [y % 4][x % 2] (Unicode braille patterns, U+2800 block).
_DOT_BITS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))
_BRAILLE_BASE = 0x2800


class BrailleCanvas:
    """A ``cols`` x ``rows`` cell canvas; dots are ``2 * cols`` wide and ``4 * rows`` tall."""

    def __init__(self, cols: int, rows: int) -> None:
        self.cols = max(cols, 0)
        self.rows = max(rows, 0)
        self._bits = [[0] * self.cols for _ in range(self.rows)]
        self._dot_style: list[list[Style | None]] = [[None] * self.cols for _ in range(self.rows)]
        self._text: dict[tuple[int, int], tuple[str, Style]] = {}

    @property
    def width_dots(self) -> int:
        return 2 * self.cols

    @property
    def height_dots(self) -> int:
        return 4 * self.rows

    def dot(self, x: float, y: float, style: Style) -> None:
        """Set the dot nearest to (x, y); the cell takes the style of its last dot."""
        xi, yi = round(x), round(y)
        if not (0 <= xi < self.width_dots and 0 <= yi < self.height_dots):
            return
        row, col = yi // 4, xi // 2
        self._bits[row][col] |= _DOT_BITS[yi % 4][xi % 2]
        self._dot_style[row][col] = style

    def line(self, x0: float, y0: float, x1: float, y1: float, style: Style, *, every: int = 1) -> None:
        """Straight line between two dots; ``every=2`` draws it dotted."""
        steps = max(math.ceil(max(abs(x1 - x0), abs(y1 - y0))), 1)
        for i in range(0, steps + 1, every):
            t = i / steps
            self.dot(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, style)

    def circle(
        self, cx: float, cy: float, r: float, style: Style, *, filled: bool = False, every: int = 1
    ) -> None:
        """Circle of radius ``r`` dots (at least one dot); ``filled`` fills the disc."""
        if filled:
            ri = math.ceil(r)
            for dy in range(-ri, ri + 1):
                half = math.sqrt(max(r * r - dy * dy, 0.0))
                for dx in range(math.floor(-half), math.ceil(half) + 1):
                    self.dot(cx + dx, cy + dy, style)
            self.dot(cx, cy, style)
            return
        steps = max(int(2 * math.pi * r), 8)
        for i in range(0, steps, every):
            a = 2 * math.pi * i / steps
            self.dot(cx + r * math.cos(a), cy + r * math.sin(a), style)

    def text(self, x: float, y: float, label: str, style: Style) -> None:
        """Write ``label`` in the cells starting at the cell holding dot (x, y); text hides dots."""
        col, row = round(x) // 2, round(y) // 4
        if not 0 <= row < self.rows:
            return
        for i, char in enumerate(label):
            if 0 <= col + i < self.cols:
                self._text[(row, col + i)] = (char, style)

    def runs(self) -> list[list[tuple[str, Style | None]]]:
        """Each row as runs of (text, style), neighbouring cells of one style merged."""
        rows: list[list[tuple[str, Style | None]]] = []
        for row in range(self.rows):
            runs: list[tuple[str, Style | None]] = []
            for col in range(self.cols):
                marker = self._text.get((row, col))
                if marker is not None:
                    char, style = marker
                elif self._bits[row][col]:
                    char, style = chr(_BRAILLE_BASE + self._bits[row][col]), self._dot_style[row][col]
                else:
                    char, style = " ", None
                if runs and runs[-1][1] is style:
                    runs[-1] = (runs[-1][0] + char, style)
                else:
                    runs.append((char, style))
            rows.append(runs)
        return rows
