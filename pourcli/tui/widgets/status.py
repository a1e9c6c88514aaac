"""The status panel: what is being poured, how the loop keeps time, and how the pour ended."""

from __future__ import annotations

import math

from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from pourcli.pouring import PourResult
from pourcli.stream import PourContext
from pourcli.tui.trace import PourTrace


def _amount(x: float, unit: str) -> str:
    return "—" if not math.isfinite(x) else f"{x:.1f} {unit}"


def status_rows(ctx: PourContext | None, trace: PourTrace, result: PourResult | None, state: str,
                fault: str = "", label: str | None = None) -> list[tuple[str, Text]]:
    """(name, value) rows of the panel; `label` (what a multi-pour job is doing) overrides the context's."""
    rows: list[tuple[str, Text | str]] = [
        ("state", Text(state, style="bold reverse" if state.startswith("abort") else "bold"))]
    run = label if label is not None else (ctx.label if ctx is not None else "")
    if run:
        rows.append(("run", run))
    if ctx is not None:
        rows += [("container", ctx.container), ("material", ctx.material), ("model", ctx.policy),
                 ("rig", ctx.rig), ("target", _amount(ctx.target, ctx.unit)),
                 ("poured", _amount(float(trace.poured()[-1]) if trace.n else math.nan, ctx.unit))]
    rate = trace.loop_rate_hz()
    rows += [("elapsed", f"{trace.elapsed_s:.2f} s"), ("phase", trace.phase or "—"),
             ("loop rate", "—" if math.isnan(rate) else f"{rate:.1f} Hz"),
             ("late max", "—" if math.isnan(trace.max_lateness_s) else f"{trace.max_lateness_s * 1000:.1f} ms")]
    if trace.dropped:
        rows.append(("dropped", f"{trace.dropped} frames (display only)"))
    if result is not None:
        err = "—" if not math.isfinite(result.error) else f"{result.error:+.1f} {result.unit}"
        style = "bold green" if result.status == "ok" else "bold red"
        rows += [("", ""), ("result", Text(str(result.status), style=style)),
                 ("poured", _amount(result.poured, result.unit)), ("error", err),
                 ("duration", f"{result.duration_s:.2f} s")]
        if result.status_reason:
            rows.append(("reason", result.status_reason))
        if result.trial:
            rows.append(("trial", result.trial.rsplit("/", 1)[-1]))
    if fault:
        rows.append(("fault", Text(fault, style="bold red")))
    return [(name, value if isinstance(value, Text) else Text(value)) for name, value in rows]


class StatusPanel(Static):
    """Context, live figures and the last result, as a two-column table."""

    plain = ""  # what the panel shows, as "name value" lines

    def show(self, ctx: PourContext | None, trace: PourTrace, result: PourResult | None, state: str,
             fault: str = "", label: str | None = None) -> None:
        rows = status_rows(ctx, trace, result, state, fault, label)
        table = Table.grid(padding=(0, 1))
        table.add_column(style="bold", no_wrap=True)
        table.add_column(overflow="fold")
        for name, value in rows:
            table.add_row(name, value)
        self.plain = "\n".join(f"{name} {value.plain}" for name, value in rows)
        self.update(table)
