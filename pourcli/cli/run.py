"""`pour run`: one robot pour to a target amount."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.text import Text

from pourcli.cli.options import ScaleOpt, check_twin
from pourcli.cli.output import can_show_dashboard, is_interactive, print_json, stderr, stdout
from pourcli.containers import load_library
from pourcli.control import MAX_TIMEOUT_S, LoopConfig, TickRecord
from pourcli.errors import BadInput, PourFailed
from pourcli.rig.factory import RIG_KINDS, RigSettings
from pourcli.workflow import PourJob, PourRequest, run_job

if TYPE_CHECKING:
    from rich.live import Live


class TickLine:
    """A one-line live display of the pour on stderr, redrawn at most 10 times a second."""

    def __init__(self, live: Live, target: float, unit: str, density: float) -> None:
        self.live, self.target, self.unit, self.density = live, target, unit, density
        self._last = 0.0

    def __call__(self, rec: TickRecord) -> None:
        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        poured = rec.weight_g / self.density
        self.live.update(Text(
            f"{rec.phase:<6} t {rec.t_s:5.1f} s  angle {rec.angle_deg:6.1f} deg  "
            f"omega {rec.omega_cmd_deg_s:+6.1f} deg/s  poured {poured:6.1f} / {self.target:g} {self.unit}"
        ))


def run(
    target: Annotated[float, typer.Option(help="Amount to pour: mL for liquids, g for grains.")],
    container: Annotated[str, typer.Option(help="Source container id (see `pour containers`).")] = "red-cup",
    material: Annotated[str, typer.Option(help="Material id (see `pour materials`).")] = "water",
    initial: Annotated[float | None, typer.Option(help="Amount in the source container [default: ~80% full].")] = None,
    policy: Annotated[
        str | None, typer.Option(help="A baseline: switch-fast, switch-slow, pid or human (the synthetic human panel).")
    ] = None,
    model: Annotated[
        str, typer.Option(help="Model id, or auto: the model GSSP specialized for the container, else M0.")
    ] = "auto",
    session: Annotated[str, typer.Option(help="Session (name or folder) the trial is written to.")] = "runs",
    seed: Annotated[int | None, typer.Option(help="Seed of the simulated rig [default: random, recorded].")] = None,
    rig: Annotated[str, typer.Option(help="sim (the simulated rig) or hardware (see `pour doctor`).")] = "sim",
    config: Annotated[str | None, typer.Option(help="Rig configuration file [default: per-user rig.toml].")] = None,
    realtime: Annotated[bool, typer.Option("--realtime", help="Pace the simulated rig in real time.")] = False,
    scale: ScaleOpt = None,
    twin: Annotated[str | None, typer.Option(help="Pour on this twin's simulated rig (`pour twin list`).")] = None,
    timeout: Annotated[float, typer.Option(
        min=1.0, max=MAX_TIMEOUT_S, help="Bring the container back after this many seconds.")] = 30.0,
    no_guard: Annotated[bool, typer.Option("--no-guard", help="Disable the overshoot guard (research only).")] = False,
    no_tui: Annotated[bool, typer.Option("--no-tui", help="No dashboard: a one-line progress display.")] = False,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document with the result.")] = False,
) -> None:
    """Pour TARGET on the rig (the simulated rig by default) and write the trial."""
    from pourcli.rig.config import resolve_scale_class

    if policy is not None and model != "auto":
        raise BadInput(f"--policy {policy} and --model {model} name two policies: give one")
    scale_class = resolve_scale_class(rig, scale, config) if rig in RIG_KINDS else None
    watching = is_interactive() and not json
    job = PourJob(
        PourRequest(target, container, material, initial),
        policy=policy,
        model=model,
        session=session,
        seed=seed,
        rig=RigSettings(rig, config, realtime=realtime or watching, scale=scale_class,
                        twin=check_twin(twin, rig, scale, [(container, material)])),
        loop=_loop_config(rig, config, guard=not no_guard, timeout_s=timeout),
    )
    if watching and not no_tui and can_show_dashboard():
        from pourcli.tui import run_with_dashboard

        outcome = run_with_dashboard(job)
    elif stderr.is_terminal:  # the one-line display; in a file or a pipe it would show nothing (it is transient)
        from rich.live import Live

        mat = load_library().material(material)
        density = 1.0 if mat.is_granular else mat.density_g_per_ml
        with Live(Text("preparing the pour..."), console=stderr, transient=True, refresh_per_second=10) as live:
            outcome = run_job(job, on_tick=TickLine(live, target, mat.unit, density))
    else:
        outcome = run_job(job)
    summary = outcome.summary
    for note in outcome.notes:
        stderr.print(note)
    if json:
        print_json(summary)
    else:
        _print_result(summary)
    if summary["status"] != "ok":
        raise PourFailed(f"{summary['status']}: {summary['status_reason']}")


def _loop_config(rig: str, config: str | None, *, guard: bool, timeout_s: float) -> LoopConfig:
    """The loop's limits; a real rig's configuration may allow a later tick on a loaded host."""
    if rig != "hardware":
        return LoopConfig(guard=guard, timeout_s=timeout_s)
    from pourcli.rig.config import load_rig_config

    loop = load_rig_config(config).loop
    return LoopConfig(guard=guard, timeout_s=timeout_s, overrun_s=loop.overrun_ms / 1000,
                      max_drift_deg=loop.max_drift_deg)


def _print_result(s: dict) -> None:
    unit = s["unit"]
    key = "g" if unit == "g" else "ml"
    poured, error = s[f"poured_{key}"], s[f"error_{key}"]
    true_poured, true_error = s[f"true_poured_{key}"], s[f"true_error_{key}"]
    status = "[green]ok[/]" if s["status"] == "ok" else f"[red]{s['status']}[/]: {escape(s['status_reason'])}"
    label = s["model"] or s["policy"]
    if poured is None:
        stdout.print(f"{s['container']} · {s['material']} · {label}: no result — {status}", soft_wrap=True)
    else:
        # On the simulated rig the truth comes first: the scale is an instrument with its own delay.
        measured = (f"poured {poured:.1f} {unit}   error {error:+.1f} {unit}" if true_poured is None else
                    f"poured {true_poured:.1f} {unit}   error {true_error:+.1f} {unit}   "
                    f"(scale read {poured:.1f} {unit}, {error:+.1f})")
        stdout.print(
            f"{s['container']} · {s['material']} · {label}   target {s[f'target_{key}']:.1f} {unit}   "
            f"{measured}   {s['duration_s']:.1f} s   {status}",
            soft_wrap=True,
        )
    if s.get("late_ticks"):
        stdout.print(f"{s['late_ticks']} late control tick(s): the host paused; see `pour doctor`", style="yellow")
    stdout.print(f"trial: {escape(str(s['trial']))}", style="dim", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command()(run)
