"""`pour record` (human demonstrations) and `pour calibrate` (the scale's response, drift and noise)."""

from __future__ import annotations

import math
import random
import sys
import time
from typing import Annotated

import typer
from rich.live import Live
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.text import Text

from pourcli import calibration as cal
from pourcli import sessions
from pourcli.cli.options import ScaleOpt, check_twin, given
from pourcli.cli.output import can_show_dashboard, print_json, stderr, stdout
from pourcli.containers import load_library
from pourcli.control import TickRecord
from pourcli.errors import BadInput
from pourcli.jobs import KeyboardRecordJob, keyboard_record_job
from pourcli.policy.human import KEY_HELP, TerminalKeys
from pourcli.pouring import PourResult
from pourcli.record.demonstrators import KeyboardDemonstrator, SyntheticDemonstrator
from pourcli.record.hardware import HardwareDemonstrator
from pourcli.record.loop import DemoResult, RecordReport
from pourcli.record.loop import record as record_demos
from pourcli.record.plans import DemoPlan, instructions, plan_demos
from pourcli.rig.config import ScaleCalibration, check_config_writable, load_rig_config, resolve_scale_class
from pourcli.rig.factory import RIG_KINDS, calibration_scale
from pourcli.workflow import check_seed

DEMONSTRATORS = ("synthetic", "keyboard", "hardware")
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document with the result.")]
ConfigOpt = Annotated[str | None, typer.Option("--config", help="Rig configuration file [default: per user].")]


# -- pour record -----------------------------------------------------------------------------


class SyntheticProgress:
    """A progress bar with the running error while many synthetic demos are recorded."""

    def __init__(self, progress: Progress, task_id: int, unit: str) -> None:
        self.progress, self.task_id, self.unit = progress, task_id, unit
        self.errors: list[float] = []

    def __call__(self, demo: DemoResult) -> None:
        error = demo.result.error
        if math.isfinite(error):
            self.errors.append(abs(error))
        mae = sum(self.errors) / len(self.errors) if self.errors else math.nan
        self.progress.update(self.task_id, advance=1,
                             info=f"{demo.plan.container:<14} last {_signed(error)} {self.unit}  "
                                  f"mean |error| {mae:5.1f} {self.unit}")


class PourScreen:
    """The keyboard demonstrator's screen: target and live poured volume, with the sensor's fluctuation."""

    def __init__(self, live: Live, unit: str, density: float) -> None:
        self.live, self.unit, self.density = live, unit, density
        self.target = math.nan
        self._last = 0.0

    def __call__(self, tick: TickRecord) -> None:
        now = time.monotonic()
        if now - self._last < 0.05:
            return
        self._last = now
        poured = tick.weight_tick_g / self.density  # unfiltered: what the scale shows
        width = 40
        filled = 0 if not math.isfinite(self.target) else int(min(1.5, max(0.0, poured / self.target)) / 1.5 * width)
        mark = int(width / 1.5)
        bar = "".join("█" if i < filled else ("|" if i == mark else "·") for i in range(width))
        self.live.update(Text(
            f"target {self.target:6.1f} {self.unit}   poured {poured:6.1f} {self.unit}   [{bar}]\n"
            f"angle {tick.angle_deg:5.1f} deg   tilt {tick.omega_cmd_deg_s:+5.1f} deg/s   {tick.phase}\n{KEY_HELP}"
        ))


class TerminalOperator:
    """Tells the operator what to do next and reads one key for each decision."""

    def __init__(self, keys: TerminalKeys, total: int, unit: str, screen: PourScreen | None = None) -> None:
        self.keys, self.total, self.unit, self.screen = keys, total, unit, screen

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        for line in instructions(plan, previous, self.total, self.unit):
            stderr.print(line, markup=False)
        if self.screen is not None:
            self.screen.target = plan.target
        return self._ask("[enter] start · s skip · q stop", {"enter": "go", "s": "skip", "q": "stop"})

    def after(self, demo: DemoResult) -> str:
        stderr.print(_demo_line(demo.result), markup=False)
        return self._ask("[enter] keep · r redo · q stop", {"enter": "keep", "r": "redo", "q": "stop"})

    def _ask(self, prompt: str, choices: dict[str, str]) -> str:
        stderr.print(prompt, style="bold", markup=False)
        self.keys()  # forget keys pressed during the pour
        while True:
            for key in self.keys():
                if key in choices:
                    return choices[key]
            time.sleep(0.02)


class AnnouncingOperator:
    """`--yes`: says what comes next and how each demo went, and records every demo without asking."""

    def __init__(self, total: int, unit: str) -> None:
        self.total, self.unit = total, unit

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        for line in instructions(plan, previous, self.total, self.unit):
            stderr.print(line, markup=False)
        return "go"

    def after(self, demo: DemoResult) -> str:
        stderr.print(_demo_line(demo.result), markup=False)
        return "keep"


def _demo_line(r: PourResult) -> str:
    reason = f": {r.status_reason}" if r.status_reason else ""
    return (f"poured {_fmt(r.poured)} {r.unit} (target {r.target:g}, error {_signed(r.error)}) "
            f"in {r.duration_s:.1f} s — {r.status}{reason}")


def record(
    demonstrator: Annotated[str, typer.Option(help="synthetic, keyboard or hardware.")] = "synthetic",
    n: Annotated[int | None, typer.Option("--n", help="Demos to record [default: 284 synthetic, else 10].")] = None,
    containers: Annotated[list[str] | None, typer.Option(
        metavar="IDS", help="Container ids, comma-separated or the option repeated [default: the nine training "
                            "containers].")] = None,
    material: Annotated[str, typer.Option(help="Material id.")] = "water",
    session: Annotated[str, typer.Option(help="Session (name or folder) the demos are written to.")] = "demos",
    seed: Annotated[int | None, typer.Option(help="Seed of the plan, people and rig [default: random].")] = None,
    config: ConfigOpt = None,
    yes: Annotated[bool, typer.Option("--yes", help="Hardware: start and keep every demo without asking, so no "
                                                    "terminal is needed (scripted runs). Each demo tares the scale "
                                                    "as soon as the one before is written: have the rig ready.")
                   ] = False,
    no_tui: Annotated[bool, typer.Option("--no-tui", help="Keyboard: no dashboard, a one-line display.")] = False,
    scale: ScaleOpt = None,
    twin: Annotated[str | None, typer.Option(help="Synthetic: demonstrate on this twin's simulated rig.")] = None,
    json: JsonOpt = False,
) -> None:
    """Record human demonstrations (kind=demo trials) for training."""
    if demonstrator not in DEMONSTRATORS:
        raise BadInput(f"--demonstrator must be one of {', '.join(DEMONSTRATORS)}, got {demonstrator!r}")
    check_seed(seed)
    scale_class = resolve_scale_class("hardware" if demonstrator == "hardware" else "sim", scale, config,
                                      hardware_by="the hardware demonstrator")
    if twin is not None and demonstrator != "synthetic":
        raise BadInput("--twin applies to the synthetic demonstrator only (the others pour on their own rig)")
    if yes and demonstrator == "keyboard":
        raise BadInput("--yes does not apply to the keyboard demonstrator: it reads the pour's keys from a terminal")
    lib = load_library()
    mat = lib.material(material)
    count = n if n is not None else (284 if demonstrator == "synthetic" else 10)
    ids = [c.strip() for value in containers for c in value.split(",") if c.strip()] if containers else None
    if ids == []:
        raise BadInput("--containers names no container: give ids separated by commas, or leave it out for "
                       "the training containers")
    seed = seed if seed is not None else random.SystemRandom().randrange(2**31)
    plans = plan_demos(count, containers=ids, material=material, seed=seed, library=lib)
    twin = check_twin(twin, scale=scale, pours=[(p.container, p.material) for p in plans])
    # Refuse what cannot run before the session folder is created.
    if demonstrator != "synthetic" and not yes and not (sys.stdin.isatty() and sys.stderr.isatty()):
        hint = " (or pass --yes to record without prompts)" if demonstrator == "hardware" else ""
        which = "stdin is not a tty" if not sys.stdin.isatty() else "stderr, where its prompts go, is not a tty"
        raise BadInput(f"the {demonstrator} demonstrator needs a terminal: {which}{hint}")
    hardware = _hardware_demonstrator(config) if demonstrator == "hardware" else None
    folder = sessions.resolve_session(session, create=True)
    density = 1.0 if mat.is_granular else mat.density_g_per_ml
    stderr.print(f"recording {len(plans)} {demonstrator} demos into {escape(str(folder))} (seed {seed})", style="dim")
    if scale_class is not None and (note := load_rig_config(config).calibration_note("sim", scale_class)):
        stderr.print(note, markup=False)
    if demonstrator == "keyboard" and can_show_dashboard() and not json and not no_tui:
        doc = _record_with_dashboard(plans, folder, config, scale_class)
    elif demonstrator == "synthetic":
        doc = _record_synthetic(plans, folder, seed, mat.unit, config, scale_class, twin).as_dict()
    elif yes:
        doc = record_demos(plans, hardware, folder, operator=AnnouncingOperator(len(plans), mat.unit)).as_dict()
    else:
        doc = _record_interactive(plans, folder, mat.unit, density, config, hardware, scale_class).as_dict()
    doc |= {"seed": seed}
    if json:
        print_json(doc)
    else:
        _print_report(doc, mat.unit)
    if doc["stopped"] and not doc["stopped"].startswith("stopped by the operator"):
        raise typer.Exit(1)


def _record_with_dashboard(plans, folder, config: str | None, scale: str | None) -> dict:
    """Keyboard demos with the loop in a child process; the dashboard forwards the keys and answers prompts."""
    from pourcli.tui import RecordDashboard, run_with_dashboard

    job = KeyboardRecordJob(tuple(plans), str(folder), config, scale)
    return run_with_dashboard(job, keyboard_record_job, dashboard=RecordDashboard, keys=True)


def _record_synthetic(plans, folder, seed: int, unit: str, config: str | None, scale: str | None,
                      twin: str | None) -> RecordReport:
    calibration = None if twin else cal.load_calibration("sim", config, scale)  # a twin reads calibrated grams
    demonstrator = SyntheticDemonstrator(seed=seed, calibration=calibration, scale=scale, twin=twin)
    columns = (TextColumn("demos"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
               TextColumn("{task.fields[info]}"))
    with Progress(*columns, console=stderr, transient=False, disable=not stderr.is_terminal) as progress:
        task_id = progress.add_task("demos", total=len(plans), info="")
        return record_demos(plans, demonstrator, folder, on_demo=SyntheticProgress(progress, task_id, unit))


def _record_interactive(plans, folder, unit: str, density: float, config: str | None,
                        hardware: HardwareDemonstrator | None, scale: str | None) -> RecordReport:
    """At the terminal: the keyboard demonstrator (`hardware` None), or a person at the real rig."""
    keys = TerminalKeys()
    calibration = cal.load_calibration("sim", config, scale)
    demonstrator = hardware or KeyboardDemonstrator(keys, calibration=calibration, scale=scale)
    with keys.cbreak(), Live(Text(""), console=stderr, transient=True, auto_refresh=False) as live:
        screen = PourScreen(live, unit, density)

        def on_tick(tick: TickRecord) -> None:
            screen(tick)
            live.refresh()

        operator = TerminalOperator(keys, len(plans), unit, screen)
        return record_demos(plans, demonstrator, folder, operator=operator, on_tick=on_tick)


def _hardware_demonstrator(config: str | None) -> HardwareDemonstrator:
    """Checks the configuration before any demo: a scale and an angle source are needed."""
    rig_config = load_rig_config(config)
    scale = rig_config.require_scale()
    angle = rig_config.resolved_angle_source()
    rig_config.check_ports_exist({"scale": scale.port, "angle source": angle.port})
    return HardwareDemonstrator(rig_config)


def _print_report(doc: dict, unit: str) -> None:
    err, dur = doc["error_stats"], doc["duration_s"]
    stdout.print(f"{doc['n_recorded']} demos in {escape(str(doc['session']))} ({doc['n_ok']} ok) "
                 f"in {doc['elapsed_s']:.1f} s")
    if err["mean"] is not None:
        stdout.print(f"error vs shown target: mean |e| {err['mean']:.2f} ± {err['sd']:.2f} {unit}, "
                     f"bias {err['bias']:+.2f} {unit}; durations {dur['min']:.1f}–{dur['max']:.1f} s")
    if doc["skipped"]:
        stdout.print(f"skipped: {len(doc['skipped'])}")
    if doc["stopped"]:
        stdout.print(f"stopped early: {doc['stopped']}", style="yellow", markup=False)


def _fmt(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.1f}"


def _signed(x: float | None) -> str:
    return "   —  " if x is None or not math.isfinite(x) else f"{x:+6.1f}"


# -- pour calibrate --------------------------------------------------------------------------


class OperatorPlacer:
    """The operator puts each mass on the hardware scale and confirms it with Enter: one line on stdin.

    A terminal or a pipe (a scripted bench) both work; stdin ending before a mass is confirmed is an
    error. Taking the masses off at the end of a procedure needs no confirmation: nothing is measured
    until the next placement, which is confirmed (the tare at the start always is).
    """

    def __init__(self) -> None:
        self.placed: float | None = None  # None: nothing asked yet

    def __call__(self, mass_g: float) -> None:
        if mass_g == 0 and self.placed:
            stderr.print("take the masses off the scale", style="bold")
            self.placed = 0.0
            return
        what = "take everything off the scale" if mass_g == 0 else f"put {mass_g:g} g on the scale (nothing else)"
        stderr.print(f"{what}, keep it still, then press Enter", style="bold")
        if not sys.stdin.readline():
            raise BadInput(f"stdin ended before the operator confirmed: {what}")
        self.placed = mass_g


def calibrate(
    ctx: typer.Context,
    mass: Annotated[list[float] | None, typer.Option("--mass", help="A known mass in grams (repeatable).")] = None,
    rig: Annotated[str, typer.Option(help="sim or hardware.")] = "sim",
    model: Annotated[str, typer.Option(help="auto, linear or quadratic.")] = "auto",
    tolerance: Annotated[float, typer.Option(help="Settled when the reading moves less than this (g).")] = 0.3,
    settle_timeout: Annotated[float, typer.Option(help="Give up on a reading after this long (s).")] = 15.0,
    drift: Annotated[float | None, typer.Option("--drift", help="Also hold a load this many seconds and report "
                                                                "drift and noise.")] = None,
    drift_mass: Annotated[float, typer.Option(help="Load for --drift in grams [default: 1 lbf].")] = cal.LBF_G,
    store: Annotated[bool, typer.Option(help="Store the fit with the rig configuration.")] = True,
    seed: Annotated[int, typer.Option(help="Seed of the simulated scale.")] = 0,
    scale: ScaleOpt = None,
    config: ConfigOpt = None,
    json: JsonOpt = False,
) -> None:
    """Fit the scale's response to known masses (tare first), store it, optionally test drift.

    On --rig hardware you put each mass on the scale and press Enter (one line on stdin: a pipe works too).
    """
    if rig not in RIG_KINDS:
        raise BadInput(f"--rig must be {' or '.join(RIG_KINDS)}, got {rig!r}")
    if model not in cal.MODELS:
        raise BadInput(f"--model must be one of {', '.join(cal.MODELS)}, got {model!r}")
    if not mass and drift is None:
        raise BadInput("give at least one known mass (--mass GRAMS, repeatable), or --drift SECONDS")
    if not (math.isfinite(tolerance) and tolerance > 0 and math.isfinite(settle_timeout) and settle_timeout > 0):
        raise BadInput("--tolerance and --settle-timeout must be positive")
    if settle_timeout < cal.SettleRule.window_s:  # (a reading is judged over that window: it could never settle)
        raise BadInput(f"--settle-timeout must be at least {cal.SettleRule.window_s:g} s, the window a reading is "
                       f"judged over; got {settle_timeout:g}")
    masses = cal.check_masses(mass) if mass else ()
    if model == "quadratic" and len(masses) < 2:  # before the operator places a mass for nothing
        raise BadInput("a quadratic fit needs at least two known masses (--mass, repeated)")
    check_seed(seed)
    if drift is None and given(ctx, "drift_mass"):
        raise BadInput("--drift-mass is the load of --drift: give --drift SECONDS too")
    if drift is not None:
        if not math.isfinite(drift) or not 10 <= drift <= cal.MAX_DRIFT_S:
            raise BadInput(f"--drift takes 10 to {cal.MAX_DRIFT_S:g} seconds, got {drift:g}")
        if not math.isfinite(drift_mass) or not 0 < drift_mass <= cal.MAX_KNOWN_MASS_G:
            raise BadInput(f"--drift-mass must be a positive number of grams up to {cal.MAX_KNOWN_MASS_G:g}, "
                           f"got {drift_mass:g}")
    scale_class = resolve_scale_class(rig, scale, config)
    rig_config = load_rig_config(config)
    if store and masses:  # before anything is measured: the fit must have somewhere to go
        check_config_writable(config, rig, scale_class or "")
    replacing = bool(rig_config.refused_calibration(rig, scale_class))  # stored, but no scale's fit
    if replacing:  # what this calibration is here to replace
        current, in_use = ScaleCalibration(), "the raw reading"
        scale_name = f"the {scale_class} scale" if rig == "sim" else "the hardware scale"
        stderr.print(f"note: the stored calibration of {scale_name} in {rig_config.path} is no scale's fit: measured "
                     f"against the raw reading{', and replaced' if store else ''}", style="yellow", soft_wrap=True,
                     markup=False)
    else:
        stored = rig_config.stored_calibration(rig, scale_class)
        current = stored or ScaleCalibration()
        in_use = "the stored calibration" if stored else "the raw reading (no calibration stored)"
    rule = cal.SettleRule(tolerance_g=tolerance, timeout_s=settle_timeout)
    doc: dict = {"rig": rig, "scale": scale_class if rig == "sim" else rig_config.require_scale().protocol}
    with calibration_scale(rig, rig_config, seed, OperatorPlacer(), scale_class) as (source, place):
        if masses:
            report = cal.calibrate(source, masses, place, current=current, model=model, rule=rule,
                                   on_point=lambda p: stderr.print(f"{p.mass_g:8.1f} g  raw {p.raw.mean:10.3f}"
                                                                   f"  ± {p.raw.std:.3f} (n {p.raw.n})", style="dim"))
            doc |= _report_doc(report)
            if report.improves or replacing:
                doc["stored"] = cal.store(report, rig, config, scale_class or "") if store else None
                current = report.chosen.calibration
            else:  # a check of a good calibration: it stands
                doc["stored"], doc["kept"] = None, report.kept_note(in_use)
        if drift is not None:
            with Progress(TextColumn("holding {task.fields[mass]:g} g"), BarColumn(), TimeElapsedColumn(),
                          console=stderr, transient=True, disable=not stderr.is_terminal) as progress:
                task_id = progress.add_task("drift", total=drift, mass=drift_mass)
                d = cal.record_drift(source, drift_mass, drift, place, apply=current.apply, rule=rule,
                                     on_progress=lambda t: progress.update(task_id, completed=t))
            doc["drift"] = _drift_doc(d)
    if json:
        print_json(doc)
    else:
        _print_calibration(doc)


def _fit_doc(fit: cal.Fit | None) -> dict | None:
    if fit is None:
        return None
    return {"coefficients": list(fit.calibration.coefficients), "residuals_g": [round(r, 4) for r in fit.residuals_g],
            "rms_g": round(fit.rms_g, 4), "max_abs_g": round(fit.max_abs_g, 4), "exact": fit.exact}


def _report_doc(r: cal.CalibrationReport) -> dict:
    points = [{"mass_g": p.mass_g, "raw": round(p.raw.mean, 4), "std": round(p.raw.std, 4), "n": p.raw.n,
               "settled_after_s": round(p.raw.waited_s, 2)} for p in (r.tare, *r.points)]
    return {"points": points, "noise_g": round(r.noise_g, 4), "before": _fit_doc(r.before),
            "linear": _fit_doc(r.linear), "quadratic": _fit_doc(r.quadratic),
            "chosen": r.chosen.model, "reason": r.reason,
            "coefficients": list(r.chosen.calibration.coefficients)}


def _drift_doc(d: cal.DriftReport) -> dict:
    water = 0.997
    return {"mass_g": round(d.mass_g, 3), "duration_s": round(d.duration_s, 2), "samples": d.n,
            "mean_g": round(d.mean_g, 3), "drift_g": round(d.drift_g, 3),
            "slope_g_per_min": round(d.slope_g_per_min, 4),
            "peak_to_peak_g": round(d.peak_to_peak_g, 3), "noise_g": round(d.noise_g, 4),
            "peak_to_peak_lbf": round(d.peak_to_peak_g / cal.LBF_G, 5),
            "peak_to_peak_ml_water": round(d.peak_to_peak_g / water, 2), "drift_ml_water": round(d.drift_g / water, 2)}


def _print_calibration(doc: dict) -> None:
    if "points" in doc:
        masses = ", ".join(f"{p['mass_g']:g}" for p in doc["points"][1:])
        stdout.print(f"residuals (g) at {masses} g:")
        for name in ("before", "linear", "quadratic"):
            f = doc[name]
            if f is not None:
                exact = "  (exact: add masses to test it)" if f["exact"] else ""
                res = ", ".join(f"{r:+.3f}" for r in f["residuals_g"])
                stdout.print(f"  {name:<9} rms {f['rms_g']:8.3f}  [{res}]{exact}")
        stdout.print(f"chosen: {doc['chosen']} ({doc['reason']})")
        for_class = f" (the {doc['scale']} scale class's; other classes keep theirs)" if doc["rig"] == "sim" else ""
        if doc.get("kept"):
            stdout.print(doc["kept"])
        else:
            stdout.print(f"stored in {doc['stored']}{for_class}" if doc["stored"] else "not stored (--no-store)")
    if "drift" in doc:
        d = doc["drift"]
        stdout.print(f"drift over {d['duration_s']:.0f} s with {d['mass_g']:g} g: {d['drift_g']:+.2f} g "
                     f"({d['drift_ml_water']:+.1f} mL water)")
        stdout.print(f"peak-to-peak of 1 s means {d['peak_to_peak_g']:.2f} g ({d['peak_to_peak_lbf']:.4f} lbf, "
                     f"{d['peak_to_peak_ml_water']:.1f} mL water), sample noise {d['noise_g']:.3f} g")


def register(app: typer.Typer) -> None:
    app.command()(record)
    app.command()(calibrate)
