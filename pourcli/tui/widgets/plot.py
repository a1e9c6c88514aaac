"""A time-series plot widget: braille lines over time with a y scale, time ticks and a legend.

Chosen by measurement (bench/bench_tui.py): building the three dashboard plots of a 160x50
frame takes 1.6 ms with this numpy braille raster and 25 ms with plotext (textual-plotext),
15x more; one full-screen plot takes 1.3 ms here (research §1: textual-plot 6.6 ms, not the
same run). Strips are rebuilt only when the data or the size changed, once per refresh.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

from pourcli.tui.widgets.braille import BLANK, BrailleCanvas

_LABEL_W = 8  # y labels: "-120.0 " plus the axis
_AXIS = Style(dim=True)
_TITLE = Style(bold=True)
_PLAIN = Style.null()  # every segment carries a style: the no-colour filter expects one


@dataclass(frozen=True)
class Series:
    name: str
    color: str
    dash: int = 0  # dashed (dots on/off) so it reads without colour too


def nice_step(span: float, n: int) -> float:
    """A 1-2-5 step that divides `span` into about `n` intervals."""
    if span <= 0 or not math.isfinite(span):
        return 1.0
    raw = span / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)


class TimePlot(Widget):
    """Lines of several series against time (s), the whole pour in view."""

    def __init__(
        self,
        title: str,
        series: Sequence[Series],
        *,
        y_span: tuple[float, float],
        t_span_s: float = 10.0,
        id: str | None = None,
    ) -> None:
        super().__init__(id=id)
        self.title = title
        self.series = tuple(series)
        self.y_span = y_span
        self.t_span_s = t_span_s
        self._t = np.zeros(0)
        self._ys: list[np.ndarray] = [np.zeros(0) for _ in self.series]
        self._strips: list[Strip] = []
        self._built_for: tuple[int, int] | None = None
        self.frames = 0  # how many times the plot was redrawn (the benchmark reads it)

    def set_data(self, t: np.ndarray, ys: Sequence[np.ndarray]) -> None:
        """Show these samples (one array per series, NaN = no value) and redraw."""
        self._t = np.asarray(t, dtype=float)
        self._ys = [np.asarray(y, dtype=float) for y in ys]
        self._built_for = None
        self.refresh()

    def limits(self) -> tuple[float, float, float]:
        """(t_end, y_lo, y_hi) of the current view."""
        t_end = max(self.t_span_s, float(self._t[-1]) * 1.05 if len(self._t) else 0.0)
        lo, hi = self.y_span
        for y in self._ys:
            finite = y[np.isfinite(y)]
            if len(finite):
                lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))
        pad = 0.05 * (hi - lo)
        return t_end, lo - pad if lo < self.y_span[0] else lo, hi + pad if hi > self.y_span[1] else hi

    def render_line(self, y: int) -> Strip:
        size = (self.size.width, self.size.height)
        if self._built_for != size:
            self._strips = self._build(*size)
            self._built_for = size
            self.frames += 1
        return self._strips[y] if y < len(self._strips) else Strip.blank(size[0], _PLAIN)

    def _build(self, width: int, height: int) -> list[Strip]:
        if width <= _LABEL_W + 4 or height < 4:
            title = Strip([Segment(self.title[:width].ljust(width), _TITLE)])
            return [title] + [Strip.blank(width, _PLAIN)] * (height - 1)
        rows, cols = height - 2, width - _LABEL_W
        canvas = BrailleCanvas(cols, rows)
        t_end, lo, hi = self.limits()
        sx = (canvas.width - 1) / t_end
        sy = (canvas.height - 1) / (hi - lo) if hi > lo else 1.0
        for k, (s, ys) in enumerate(zip(self.series, self._ys, strict=True)):
            n = min(len(self._t), len(ys))
            canvas.polyline(self._t[:n] * sx, (hi - ys[:n]) * sy, k, s.dash)
        styles = [Style(color=s.color) for s in self.series]
        return [self._title_strip(width)] + [
            self._plot_strip(canvas, r, rows, lo, hi, styles) for r in range(rows)
        ] + [self._time_axis(cols, t_end)]

    def _title_strip(self, width: int) -> Strip:
        segs = [Segment(self.title, _TITLE)]
        for s in self.series:
            segs += [Segment("   ", _PLAIN), Segment("━━" if not s.dash else "╍╍", Style(color=s.color)),
                     Segment(f" {s.name}", _PLAIN)]
        return Strip(segs).crop(0, width).extend_cell_length(width, _PLAIN)

    def _plot_strip(self, canvas: BrailleCanvas, r: int, rows: int, lo: float, hi: float,
                    styles: list[Style]) -> Strip:
        label = ""
        label_rows = {0: hi, rows - 1: lo, (rows - 1) // 2: (hi + lo) / 2}
        if r in label_rows:
            v = label_rows[r]
            label = f"{v:.0f}" if abs(hi - lo) >= 20 else f"{v:.1f}"
        segs = [Segment(f"{label:>{_LABEL_W - 2}} ┤" if label else " " * (_LABEL_W - 1) + "│", _AXIS)]
        for text, owner in canvas.row_runs(r):
            segs.append(Segment(text, styles[owner] if owner != BLANK else _PLAIN))
        return Strip(segs)

    def _time_axis(self, cols: int, t_end: float) -> Strip:
        line = [" "] * cols
        step = nice_step(t_end, max(2, cols // 12))
        k = 0
        while k * step <= t_end:
            pos = round(k * step / t_end * (2 * cols - 1)) // 2
            text = f"{k * step:g}"
            if pos + len(text) <= cols and all(c == " " for c in line[max(0, pos - 1):pos + len(text)]):
                line[pos:pos + len(text)] = text
            k += 1
        suffix = " s"
        axis = "".join(line).rstrip()
        axis = (axis + suffix) if len(axis) + 2 <= cols else axis
        return Strip([Segment(" " * _LABEL_W, _AXIS), Segment(axis.ljust(cols), _AXIS)])
