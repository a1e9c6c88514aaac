"""`pour twin fit|list|show`: a digital twin of the user's own rig (`--twin` elsewhere: `options.check_twin`)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.status import Status
from rich.table import Table

from pourcli.cli.options import check_plot_path
from pourcli.cli.output import print_json, stderr, stdout
from pourcli.errors import BadInput

app = typer.Typer(no_args_is_help=True)


@app.callback()
def twin() -> None:
    """Digital twins: the simulated rig fitted to your own rig's pours.

    A twin comes from `pour twin fit`; `--twin NAME` on run, eval, practice, gssp and synthetic
    record pours on it.
    """


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="twin")


def _trials(session_names: list[str], container: str) -> list:
    """The pours of the sessions (demos, runs, practices that ended ok) as (session/file, Trial)."""
    from pourcli import sessions

    out, seen = [], set()
    for name in session_names:
        folder = sessions.resolve_session(name)
        if folder.resolve() in seen:  # (its trials would be fitted and held out at once)
            raise BadInput(f"session {name} is named twice: give each session once")
        seen.add(folder.resolve())
        found = [(f"{folder.name}/{p.name}", sessions.read_trial(p)) for p in sessions.list_trials(folder)]
        pours = [(n, t) for n, t in found if t.kind != "calibration" and t.status == "ok"]
        if not pours:
            raise BadInput(f"session {folder.name}: no usable raw weight data (no finished pour)")
        other = sorted({t.container for _, t in pours} - {container})
        if other:
            raise BadInput(f"session {folder.name} holds trials of another container ({', '.join(other)}), "
                           f"not only the {container}")
        out += pours
    return out


@app.command("fit")
def fit_cmd(
    session_names: Annotated[list[str], typer.Argument(metavar="SESSION...", help="Sessions recorded on the rig.")],
    container: Annotated[str, typer.Option(help="The source container the pours were made with.")],
    out: Annotated[str, typer.Option(help="Name of the new twin (twins/<name>/).")],
    material: Annotated[str | None, typer.Option(help="The liquid [default: the trials' own].")] = None,
    max_evaluations: Annotated[int, typer.Option(min=4, help="Budget of physics runs of the fit.")] = 400,
    plot: Annotated[Path | None, typer.Option(help="Also write the held-out traces to this PNG.")] = None,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Fit the simulated rig to pours recorded on a real rig; writes twins/<name>/ with the fit report."""
    from pourcli import sessions
    from pourcli.containers import load_library
    from pourcli.twin import fit, report, store

    store.check_new_name(out)
    if plot is not None:
        check_plot_path(plot, formats=(".png",))  # before the fit: a bad path must not cost it
    lib = load_library()
    c = lib.container(container)
    trials = _trials(session_names, c.id)
    liquids = sorted({t.material for _, t in trials})
    if material is None and len(liquids) > 1:
        raise BadInput(f"the trials pour several materials ({', '.join(liquids)}): choose one with --material")
    m = lib.material(material or liquids[0])
    with Status("fitting the twin...", console=stderr, spinner="dots") as status:

        def on_progress(p: fit.FitProgress) -> None:
            best = f", objective {p.best:.4g} g^2" if p.best == p.best else ""
            status.update(f"fitting the twin: {p.stage} (physics run {p.evaluations}/{max_evaluations}{best})")

        result = fit.fit(trials, c, m, max_evaluations=max_evaluations, on_progress=on_progress)
    doc = report.fit_report(result)
    held = {r.name for r in result.held_out}
    sources = [{"trial": n, "path": str(t.path), "kind": t.kind, "rig": t.rig, "sha256": store.sha256_of(t.path),
                "held_out": n in held} for n, t in trials]
    twin_doc = {"container": c.id, "material": m.id, "created_at": sessions.now_iso(),
                "params": doc["params"], "defaults": doc["defaults"], "trials": sources, "report": doc}
    with tempfile.TemporaryDirectory() as tmp:
        attachments = {}
        if plot is not None:
            report.plot(result, Path(tmp) / "fit.png")
            attachments["fit.png"] = Path(tmp) / "fit.png"
        folder = store.save(out, twin_doc, attachments)
        if plot is not None:
            plot.write_bytes((folder / "fit.png").read_bytes())
    if json:
        print_json({"twin": out, "path": str(folder), "plot": str(plot) if plot else None, **twin_doc})
        return
    _print_twin(out, twin_doc)
    stdout.print(f"twin: {escape(str(folder))}" + (f"   plot: {escape(str(plot))}" if plot else ""), style="dim")


@app.command("list")
def list_cmd(json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False) -> None:
    """The twins of the workspace."""
    from pourcli.twin import store

    twins, broken = store.list_twins()
    rows = []
    for t in twins:
        summary = t.doc["report"]["held_out_summary"]["twin"]  # (the shape is checked when it is read)
        rows.append({"name": t.name, "container": t.container, "material": t.material,
                     "created_at": t.doc["created_at"], "trials": len(t.doc["trials"]),
                     "held_out_max_abs_final_error_ml": summary.get("max_abs_final_error_ml")})
    rows += [{"name": name, "error": why} for name, why in broken]
    if json:
        print_json(rows)
        return
    if not rows:
        stdout.print("no twins yet: pour twin fit SESSION... --container ID --out NAME")
        return
    table = Table("name", "container", "material", "trials", "held-out max |final error|", "created",
                  title="Twins")
    for r in rows:
        if "error" in r:
            table.add_row(r["name"], f"[red]broken: {escape(r['error'])}[/]", "", "", "", "")
            continue
        worst = r["held_out_max_abs_final_error_ml"]
        table.add_row(r["name"], r["container"], r["material"], str(r["trials"]),
                      "-" if worst is None else f"{worst:.2f} mL", r["created_at"])
    stdout.print(table)


@app.command("show")
def show_cmd(
    name: Annotated[str, typer.Argument(help="The twin's name.")],
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """A twin's parameters against the defaults, its trials and its held-out check."""
    from pourcli.twin import store

    t = store.load(name)
    if json:
        print_json({**t.doc, "path": str(t.path)})
        return
    _print_twin(name, t.doc)
    stdout.print(f"twin: {escape(str(t.path))}", style="dim")


_LABELS = {
    "lip_cd": ("lip discharge coefficient", "", 3),
    "capillary_mm": ("capillary hold-back", "mm", 2),
    "drop_mm": ("drop height", "mm", 0),
    "motor_lag_s": ("motor lag", "s", 3),
    "surface_frequency_factor": ("surface mode frequency (x formula)", "", 2),
    "surface_damping_factor": ("surface mode damping (x formula)", "", 2),
    "scale_natural_hz": ("scale natural frequency", "Hz", 2),
    "scale_damping": ("scale damping", "", 2),
    "scale_filter_tau_s": ("scale low-pass (each stage)", "s", 3),
    "scale_delay_s": ("scale delay (beyond its link)", "s", 3),
    "scale_rate_hz": ("scale rate", "Hz", 1),
    "scale_nonlinearity": ("scale nonlinearity", "", 4),
    "scale_noise_g": ("scale noise", "g", 3),
}


def _print_twin(name: str, doc: dict) -> None:
    rep = doc["report"]
    params = Table("parameter", "default", "twin", title=f"Twin {name}: {doc['container']} · {doc['material']}")
    params.add_row("scale class", doc["defaults"]["scale_class"], doc["params"]["scale_class"])
    for key, (label, unit, digits) in _LABELS.items():
        if key in doc["params"]:
            suffix = f" {unit}" if unit else ""
            default, fitted = doc["defaults"][key], doc["params"][key]
            params.add_row(label, f"{default:.{digits}f}{suffix}", f"{fitted:.{digits}f}{suffix}")
    stdout.print(params)
    held = Table("held-out trial", "recorded (g)", "RMS default (g)", "RMS twin (g)", "final default (mL)",
                 "final twin (mL)", title="Held-out pours: default simulator vs twin")
    for r in rep["held_out"]:
        held.add_row(r["trial"], _figure(r["recorded_g"], ".1f"), _figure(r["default"]["trace_rms_g"], ".2f"),
                     _figure(r["twin"]["trace_rms_g"], ".2f"), _figure(r["default"]["final_error_ml"], "+.2f"),
                     _figure(r["twin"]["final_error_ml"], "+.2f"))
    stdout.print(held)
    s = rep["held_out_summary"]
    lag = "" if rep["motor_lag_identified"] else " (motor lag: no motor commands in the trials, default kept)"
    worst_default, worst_twin = s["default"]["max_abs_final_error_ml"], s["twin"]["max_abs_final_error_ml"]
    stdout.print(f"{rep['train_trials']} trials fitted, {rep['held_out_trials']} held out; max |final error| "
                 f"default {_figure(worst_default, '.2f')} mL, twin {_figure(worst_twin, '.2f')} mL{lag}")


def _figure(value: float | None, spec: str) -> str:
    """A report figure; the report holds null for one that was not finite."""
    return "n/a" if value is None else format(value, spec)
