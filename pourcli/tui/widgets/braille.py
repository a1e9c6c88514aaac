"""A braille raster: polylines drawn into 2x4 dots per terminal cell with numpy, no Textual.

Each cell keeps the bits of its eight dots and the series that drew into it last (its colour).
Drawing is vectorised: a 1200-point polyline costs well under a millisecond.
"""

from __future__ import annotations

import numpy as np

# Dot (row 0..3, column 0..1) inside a cell -> its bit in the Unicode braille block (U+2800).
_DOT_BITS = np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.uint8)
BLANK = -1


class BrailleCanvas:
    """`rows` x `cols` cells = (4 rows) x (2 cols) dots; dot (0, 0) is the top left."""

    def __init__(self, cols: int, rows: int) -> None:
        self.cols, self.rows = max(cols, 0), max(rows, 0)
        self.bits = np.zeros((self.rows, self.cols), dtype=np.uint8)
        self.owner = np.full((self.rows, self.cols), BLANK, dtype=np.int8)

    @property
    def width(self) -> int:
        return 2 * self.cols

    @property
    def height(self) -> int:
        return 4 * self.rows

    def polyline(self, x: np.ndarray, y: np.ndarray, series: int, dash: int = 0) -> None:
        """Draw the line through the points (x, y) in dot coordinates (floats; NaN breaks the line).

        `dash` > 0 keeps only every other run of `dash` dots (a dashed line, readable without colour).
        """
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if len(x) == 0 or self.rows == 0 or self.cols == 0:
            return
        if len(x) == 1:
            px, py = x, y
        else:
            x0, y0, x1, y1 = x[:-1], y[:-1], x[1:], y[1:]
            ok = np.isfinite(x0) & np.isfinite(y0) & np.isfinite(x1) & np.isfinite(y1)
            x0, y0, x1, y1 = x0[ok], y0[ok], x1[ok], y1[ok]
            if len(x0) == 0:
                return
            # Enough samples per segment to touch every dot it crosses, bounded by the canvas size.
            span = np.maximum(np.abs(x1 - x0), np.abs(y1 - y0))
            n = np.minimum(np.ceil(span), self.width + self.height).astype(np.int64) + 1
            seg = np.repeat(np.arange(len(n)), n)
            start = np.cumsum(n) - n
            frac = (np.arange(int(n.sum())) - start[seg]) / np.maximum(n[seg] - 1, 1)
            px = x0[seg] + (x1 - x0)[seg] * frac
            py = y0[seg] + (y1 - y0)[seg] * frac
        self.dots(px, py, series, dash)

    def dots(self, x: np.ndarray, y: np.ndarray, series: int, dash: int = 0) -> None:
        """Set the dots nearest to (x, y); points off the canvas are skipped."""
        ok = np.isfinite(x) & np.isfinite(y)
        xi = np.rint(x[ok]).astype(np.int64)
        yi = np.rint(y[ok]).astype(np.int64)
        inside = (xi >= 0) & (xi < self.width) & (yi >= 0) & (yi < self.height)
        xi, yi = xi[inside], yi[inside]
        if dash > 0:
            keep = (xi // dash) % 2 == 0
            xi, yi = xi[keep], yi[keep]
        r, c = yi // 4, xi // 2
        np.bitwise_or.at(self.bits, (r, c), _DOT_BITS[yi % 4, xi % 2])
        self.owner[r, c] = series

    def row_text(self, row: int) -> str:
        """The characters of one cell row (blank cells are spaces)."""
        bits = self.bits[row]
        return "".join(chr(0x2800 + int(b)) if b else " " for b in bits)

    def row_runs(self, row: int) -> list[tuple[str, int]]:
        """One cell row as runs of (text, series) with the same colour; blank runs have series BLANK."""
        owner = np.where(self.bits[row] == 0, BLANK, self.owner[row])
        text = self.row_text(row)
        if self.cols == 0:
            return []
        cuts = np.flatnonzero(np.diff(owner)) + 1
        bounds = [0, *cuts.tolist(), self.cols]
        return [(text[a:b], int(owner[a])) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
