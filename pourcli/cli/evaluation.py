"""`pour eval`: the paper's accuracy table and actual-vs-target plots."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from pourcli import evaluate, sessions
from pourcli.cli.options import ScaleOpt, check_plot_path, check_twin, scale_read_by
from pourcli.cli.output import print_json, stderr, stdout
from pourcli.containers import load_library
from pourcli.control import LoopConfig
from pourcli.errors import Interrupted, OperationFailed
from pourcli.evaluate import MAX_POURS
from pourcli.pouring import PourStopped, hang_counts
from pourcli.rig.factory import RigSettings, calibration_note
from pourcli.workflow import DEFAULT_BASELINE, JobError, check_seed, named_policy


def _split(values: list[str] | None, option: str) -> list[str]:
    """Ids given comma-separated, or with the option repeated (every use counts, not the last)."""
    ids = [v.strip() for value in values or [] for v in value.split(",") if v.strip()]
    if values is not None and not ids:
        raise JobError(f"{option} names no id: give ids separated by commas, or leave it out for its default")
    if twice := next((i for k, i in enumerate(ids) if i in ids[:k]), None):
        raise JobError(f"{option} names {twice} twice: each is evaluated once")
    return ids


def _default_spec() -> dict:
    """The default model when one exists (shipped or in the workspace), else the default baseline."""
    from pourcli.learn import registry

    if registry.model_exists(registry.DEFAULT_MODEL_ID):
        return {"model": registry.DEFAULT_MODEL_ID}
    return {"policy": DEFAULT_BASELINE}


def eval_cmd(
    containers: Annotated[list[str] | None, typer.Option(
        metavar="IDS", help="Container ids, comma-separated or the option repeated [default: red-cup].")] = None,
    materials: Annotated[list[str] | None, typer.Option(
        metavar="IDS", help="Material ids, comma-separated or the option repeated [default: water].")] = None,
    pours: Annotated[int, typer.Option(min=1, max=MAX_POURS, help="Pours per container/material and policy.")] = 15,
    model: Annotated[list[str] | None, typer.Option(
        metavar="IDS", help="Model id(s) to evaluate, comma-separated or the option repeated.")] = None,
    policy: Annotated[list[str] | None, typer.Option(
        metavar="NAMES", help="Baseline(s) to evaluate, comma-separated or the option repeated.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the amounts and of the simulated rig.")] = 0,
    plot: Annotated[Path | None, typer.Option(help="Write actual-vs-target scatter plots to this PNG.")] = None,
    session: Annotated[str | None, typer.Option(help="Session for the eval trials [default: eval-<time>].")] = None,
    guard: Annotated[bool, typer.Option(
        "--guard/--no-guard",
        help="Measure with the overshoot guard on; off by default, the paper's protocol (the policy alone).",
    )] = False,
    scale: ScaleOpt = None,
    twin: Annotated[str | None, typer.Option(help="Pour on this twin's simulated rig (`pour twin list`).")] = None,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Pour N times per container/material with random amounts and report mu_e, sigma_e, duration.

    On the simulated rig the errors are scored against the mass really received, with the
    scale's reading beside them; on hardware the scale is the only measurement.
    """
    from pourcli.rig.config import resolve_scale_class

    check_seed(seed)
    if plot is not None:
        check_plot_path(plot)  # before the pours: a bad path must not cost the table
    scale_class = resolve_scale_class("sim", scale)
    pairs = [(c, m) for c in _split(containers or ["red-cup"], "--containers")
             for m in _split(materials or ["water"], "--materials")]
    rig = RigSettings(scale=scale_class, twin=check_twin(twin, scale=scale, pours=pairs))  # (before the session)
    read_by = scale_read_by(scale_class, rig.twin)
    lib = load_library()
    cases = [(lib.container(c), lib.material(m)) for c, m in pairs]
    if not cases:
        raise JobError("give at least one container and one material")
    specs = [{"model": m} for m in _split(model, "--model")] + [{"policy": p} for p in _split(policy, "--policy")]
    policies = [named_policy(**spec) for spec in (specs or [_default_spec()])]
    folder = sessions.resolve_session(session or evaluate.eval_session_name(), create=True)
    if note := calibration_note(RigSettings(scale=scale_class)):
        stderr.print(note)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=stderr, transient=True) as progress:
        task_id = progress.add_task("evaluating", total=len(cases) * len(policies) * pours)

        finished = [0]

        def on_pour(label: str, done: int, total: int) -> None:
            progress.update(task_id, completed=done, description=label)
            finished[0] = done

        rows: list[evaluate.EvalRow] = []
        try:
            evaluate.evaluate(cases, policies, rig=rig, loop=LoopConfig(guard=guard), pours=pours, seed=seed,
                              session=folder, on_pour=on_pour, rows=rows)
        except (PourStopped, KeyboardInterrupt):  # the stopped pour ended upright and its trial is written
            total = len(cases) * len(policies) * pours
            measured = [r for r in rows if r.pours]
            if measured and not json:
                stdout.print(_table(measured, guard=guard, seed=seed, scale=read_by))
            raise Interrupted(f"stopped after {finished[0]} of {total} pours; their trials are in {folder}",
                              {"session": folder.name, "pours_done": finished[0], "pours": total,
                               "results": [r.to_json() for r in measured]}) from None
    plot_error = None
    if plot is not None:
        try:
            evaluate.plot(rows, plot)
        except OSError as e:  # the folder was checked before the pours; the table must not be lost now
            plot_error = f"--plot {plot}: cannot write it ({e.strerror or e}); the table stands, trials in {folder}"
    written = plot if plot is not None and plot_error is None else None
    if json:
        scored = "truth" if any(r.scored_against == "truth" for r in rows) else "scale"
        print_json({"session": folder.name, "seed": seed, "pours": pours, "guard": guard, "scale": read_by,
                    "twin": twin or "", "scored_against": scored, "plot": str(written) if written else None,
                    **({"plot_error": plot_error} if plot_error else {}), "results": [r.to_json() for r in rows]})
    else:
        stdout.print(_table(rows, guard=guard, seed=seed, scale=read_by))
        plotted = f"   plot: {escape(str(written))}" if written else ""
        stdout.print(f"trials: {escape(str(folder))}{plotted}", style="dim")
    if plot_error:
        raise OperationFailed(plot_error)


def _table(rows: list[evaluate.EvalRow], *, guard: bool, seed: int, scale: str) -> Table:
    """μe and σe as scored (the truth on the sim) and, where that is the truth, as the scale read them."""
    truth = any(r.scored_against == "truth" for r in rows)
    scored = "against the truth, scale reading beside" if truth else "by the scale"
    table = Table("container", "material", "policy / model", "n", "μe", "σe",
                  title=f"Errors of pouring (guard {'on' if guard else 'off'}, scored {scored}, scale {scale}, "
                        f"seed {seed})")
    if truth:
        table.add_column("μe (scale)")
        table.add_column("σe (scale)")
    table.add_column("mean duration (s)")
    table.add_column("guard · stall · timeout")  # the pours a guard ended, or that never finished
    for r in rows:
        cells = [r.container, r.material, r.label, str(len(r.pours)), _ml(r.mu_e, r.unit), _ml(r.sigma_e, r.unit)]
        if truth:
            cells += [_ml(r.mu_e_scale, r.unit), _ml(r.sigma_e_scale, r.unit)]
        hangs = hang_counts(r.pours)
        table.add_row(*cells, f"{r.mean_duration_s:.2f}",
                      f"{hangs['n_guard_tripped']} · {hangs['n_stall_tripped']} · {hangs['n_timed_out']}")
    return table


def _ml(x: float, unit: str) -> str:
    """A figure of the table; "-" where there is none (σe of one pour, μe of pours without a result)."""
    return f"{x:.2f} {unit}" if math.isfinite(x) else "-"


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_cmd)
