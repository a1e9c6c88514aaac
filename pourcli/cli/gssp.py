"""`pour practice`, `pour gssp` and `pour models`: practicing, fine-tuning from practice, lineage."""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.tree import Tree

from pourcli import sessions
from pourcli.cli.options import ScaleOpt, check_twin, flag, given, scale_read_by
from pourcli.cli.output import can_show_dashboard, print_json, stderr, stdout
from pourcli.containers import load_library
from pourcli.errors import Interrupted
from pourcli.evaluate import MAX_POURS
from pourcli.gssp import algorithm as gssp
from pourcli.gssp.practice import GsspError, parse_amounts, practice, practice_amounts
from pourcli.gssp.state import (
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_N,
    DEFAULT_THRESHOLD,
    GsspConfig,
    Iteration,
    result_json,
)
from pourcli.jobs import GsspJob, PracticeJob, Stopped, gssp_job, practice_job
from pourcli.pouring import Amounts, PourResult, PourStopped, error_stats, hang_counts
from pourcli.practice_plan import DEFAULT_PLAN, PLANS
from pourcli.workflow import check_seed

PlanOpt = Annotated[str, typer.Option(
    help="How practice amounts are chosen: random (the paper's) or active (where the model erred, and "
         "the poured amounts so far leave gaps)."
)]


def register(app: typer.Typer) -> None:
    app.command("practice")(practice_cmd)
    app.command("gssp")(gssp_cmd)
    app.command("models")(models_cmd)


def _stamp(prefix: str) -> str:
    return prefix + "-" + sessions.now_iso()[:19].replace(":", "").replace("-", "").replace("T", "-")


def _fmt(x: float | None, unit: str = "") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}{' ' + unit if unit else ''}"


NoTuiOpt = Annotated[bool, typer.Option("--no-tui", help="No dashboard: a progress bar on stderr.")]


def _watching(json: bool, no_tui: bool) -> bool:
    """The dashboard shows the run when stdin and stdout are a terminal, unless --json or --no-tui."""
    return can_show_dashboard() and not json and not no_tui


def _default_model() -> str:
    from pourcli.learn import registry

    return registry.DEFAULT_MODEL_ID


# -- pour practice ---------------------------------------------------------------------------


def practice_cmd(
    ctx: typer.Context,
    n: Annotated[int, typer.Option("--n", min=1, max=MAX_POURS, help="Number of practices.")] = 10,
    container: Annotated[str, typer.Option(help="Source container id.")] = "red-cup",
    material: Annotated[str, typer.Option(help="Material id.")] = "water",
    model: Annotated[str | None, typer.Option(help="Model id [default: M0].")] = None,
    amounts: Annotated[
        str | None, typer.Option(help="Given requirements instead of random ones: INITIAL:TARGET,... (mL or g).")
    ] = None,
    session: Annotated[str | None, typer.Option(help="Session for the trials [default: practice-<time>].")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the amounts and the rig [default: random].")] = None,
    plan: PlanOpt = DEFAULT_PLAN,
    no_guard: Annotated[bool, typer.Option("--no-guard", help="Disable the overshoot guard (research only).")] = False,
    scale: ScaleOpt = None,
    twin: Annotated[str | None, typer.Option(help="Pour on this twin's simulated rig (`pour twin list`).")] = None,
    no_tui: NoTuiOpt = False,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Practice: pour N times with a model and log each pour as a kind=practice trial."""
    from pourcli.learn import registry
    from pourcli.rig.config import resolve_scale_class

    scale_class = resolve_scale_class("sim", scale)
    twin = check_twin(twin, scale=scale, pours=[(container, material)])

    check_seed(seed)
    lib = load_library()
    c, m = lib.container(container), lib.material(material)
    seed = seed if seed is not None else random.SystemRandom().randrange(2**20)
    if plan not in PLANS:
        raise GsspError(f"unknown --plan {plan!r} (known: {', '.join(PLANS)})")
    if amounts is not None and (contradicting := given(ctx, "n", "plan")):
        raise GsspError(f"--amounts gives the requirements: leave out {' and '.join(map(flag, contradicting))}")
    reqs: list[Amounts] | int = (parse_amounts(amounts, c, m) if amounts is not None
                                 else n if plan == "active" else practice_amounts(c, m, n, seed))
    model_id = model or _default_model()
    policy = registry.load_model(model_id).policy()  # a missing model fails before the session is made
    folder = sessions.resolve_session(session or _stamp("practice"), create=True)
    _say_calibration_note(scale_class, twin)
    about = {"session": folder.name, "model": model_id, "container": c.id, "material": m.id, "unit": m.unit,
             "seed": seed, "plan": "given" if amounts is not None else plan, "guard": not no_guard,
             "scale": scale_read_by(scale_class, twin), "twin": twin or ""}  # what it says, finished or stopped
    if _watching(json, no_tui):
        from pourcli.tui import run_with_dashboard

        job = PracticeJob(model_id, c.id, m.id, reqs if isinstance(reqs, int) else tuple(reqs), str(folder), seed,
                          guard=not no_guard,
                          scale=scale_class, twin=twin)
        outcome = run_with_dashboard(job, practice_job)
        done = outcome.done if isinstance(outcome, Stopped) else outcome
        for k, r in enumerate(done):
            stderr.print(_practice_line(k, r, m.unit))
        if isinstance(outcome, Stopped):
            raise _practice_stopped(outcome.reason, folder, done, about)
        records = outcome
    else:
        records = _practice_with_progress(policy, c, m, reqs, folder, seed, guard=not no_guard, scale=scale_class,
                                          quiet=json, twin=twin, about=about)
    doc = _practice_doc(about, records)
    if json:
        print_json(doc)
        return
    stdout.print(f"mean error {_fmt(doc['mu_e'], m.unit)} (sd {_fmt(doc['sigma_e'], m.unit)}) over "
                 f"{doc['n']} practices; trials: {folder}")


def _practice_doc(about: dict, records: Sequence[PourResult]) -> dict:
    """`pour practice --json`: the run, the practices' error statistics and hang counts, each practice."""
    return {**about, **error_stats(records).to_json(about["unit"]), **hang_counts(records),
            "practices": [result_json(r) | {"trial": r.trial} for r in records]}  # (the path, as run's and eval's)


def _practice_with_progress(policy, c, m, reqs, folder: Path, seed: int, *, guard: bool, scale: str | None,
                            quiet: bool, twin: str | None, about: dict) -> list[PourResult]:
    """Practice with a progress bar and one line per practice on stderr."""
    with _pour_progress() as progress:
        task = progress.add_task(f"practising {c.id} · {m.id}", total=reqs if isinstance(reqs, int) else len(reqs))
        done: list[PourResult] = []

        def on_pour(r: PourResult) -> None:
            progress.advance(task)
            if not quiet:
                progress.console.print(_practice_line(len(done), r, m.unit))
            done.append(r)

        try:
            return practice(policy, c, m, reqs, session=folder, seed=seed, guard=guard, scale=scale, on_pour=on_pour,
                            twin=twin)
        except (PourStopped, KeyboardInterrupt) as e:
            raise _practice_stopped(str(e) or "interrupted", folder, done, about) from None


def _practice_stopped(reason: str, folder: Path, done: Sequence[PourResult], about: dict) -> Interrupted:
    """Ctrl-C or SIGTERM during practice: the finished practices are kept (exit code 130/143)."""
    return Interrupted(f"stopped ({reason}): {len(done)} finished practices kept in {folder}",
                       _practice_doc(about, done))


def _practice_line(k: int, r: PourResult, unit: str) -> str:
    return (f"practice {k + 1}: initial {r.initial:g} {unit}  target {r.target:g} {unit}  "
            f"poured {_fmt(r.poured, unit)}  error {_signed(r.error, unit)}  {r.status}")


def _signed(x: float, unit: str) -> str:
    return "-" if math.isnan(x) else f"{x:+.2f} {unit}"


def _pour_progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=stderr, transient=True)


# -- pour gssp -------------------------------------------------------------------------------


class _Progress(gssp.Listener):
    """Rich progress on stderr: one bar per stage of pours, one per fine-tuning, iteration lines."""

    def __init__(self, progress: Progress, quiet: bool) -> None:
        self.progress, self.quiet = progress, quiet
        self.task: int | None = None

    def _replace(self, description: str, total: int) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
        self.task = self.progress.add_task(description, total=total)

    def stage(self, text: str, total: int, finished: Sequence[PourResult] = (), kind: str = "practice") -> None:
        self._replace(text, total)
        if self.task is not None:
            self.progress.update(self.task, completed=len(finished))

    def pour_done(self, record: PourResult, done: int, total: int) -> None:
        if self.task is not None:
            self.progress.update(self.task, completed=done)

    def iteration_done(self, iteration: Iteration, threshold: float | None, unit: str, last: bool = False) -> None:
        verdict = ""
        if threshold is not None and iteration.mean_error is not None:
            verdict = ("  under the threshold: done" if iteration.mean_error < threshold
                       else "  the last round: ending with the model that erred least" if last else "  fine-tuning")
        self.progress.console.print(f"iteration {iteration.index} ({iteration.model}): mean error of "
                                    f"{len(iteration.pours)} practices {_fmt(iteration.mean_error, unit)}{verdict}")

    def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int) -> Callable | None:
        self._replace(f"fine-tuning {parent} -> {model_id} on {n_trials} trials", epochs)

        def on_epoch(r) -> None:
            if self.task is not None:
                self.progress.update(self.task, completed=r.epoch)

        return on_epoch


def gssp_cmd(
    ctx: typer.Context,
    mode: Annotated[str, typer.Option(help="batch: practice once, fine-tune once; gradual: Algorithm 1.")] = "gradual",
    container: Annotated[str, typer.Option(help="Source container id.")] = "wine-bottle",
    material: Annotated[str, typer.Option(help="Material id.")] = "water",
    model: Annotated[str | None, typer.Option(help="Base model id [default: M0].")] = None,
    n: Annotated[
        int | None, typer.Option("--n", help="Practices per iteration [default: batch 36, gradual 10].")
    ] = None,
    threshold: Annotated[
        float, typer.Option(help="Gradual: stop once the practices' mean error is under this (mL or g).")
    ] = DEFAULT_THRESHOLD,
    max_iterations: Annotated[int, typer.Option(
        help="Gradual: at most this many fine-tunes; a last round practises with the last model, and "
             "a run that never got under the threshold ends with the model whose practices erred least.")] = (
        DEFAULT_MAX_ITERATIONS
    ),
    epochs: Annotated[int | None, typer.Option(
        help="Fine-tuning epochs per model [default: batch 240 at lr 3e-3, gradual 300 at 1e-3].")] = None,
    with_demos: Annotated[
        list[str] | None, typer.Option(help="Also fine-tune on this session's demonstrations (repeatable).")
    ] = None,
    eval_pours: Annotated[int, typer.Option(help="Pours of the before/after evaluation (0: none).")] = 15,
    eval_seed: Annotated[int, typer.Option(help="Seed of the evaluation amounts (as `pour eval --seed`).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of the practice amounts, rig and training.")] = 0,
    session: Annotated[
        str | None, typer.Option(help="Practice session; if it holds this run, continue it [default: gssp-<time>].")
    ] = None,
    resume: Annotated[str | None, typer.Option(help="Continue the GSSP run stored in this session.")] = None,
    plan: PlanOpt = DEFAULT_PLAN,
    rehearse: Annotated[bool, typer.Option(
        "--rehearse", help="Mix as many of the base model's demos as practices into each fine-tune.")] = False,
    no_guard: Annotated[bool, typer.Option(
        "--no-guard", help="Practise without the overshoot guard (research only).")] = False,
    eval_guard: Annotated[bool, typer.Option(
        "--eval-guard", help="Evaluate with the overshoot guard on (off by default, as `pour eval`).")] = False,
    scale: ScaleOpt = None,
    twin: Annotated[str | None, typer.Option(help="Practise and evaluate on this twin's simulated rig.")] = None,
    no_tui: NoTuiOpt = False,
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Generalize a model to a container/material by self-supervised practicing (GSSP)."""
    from pourcli.rig.config import resolve_scale_class

    if resume is not None:
        if scale is not None or twin is not None:
            raise GsspError("--scale and --twin cannot change a run being resumed: it keeps the rig it started with")
        folder = sessions.resolve_session(resume)
        sessions.check_write_through(folder, resume)  # (resuming writes: a link is held to the same rule)
        state = gssp.resume(folder)
        asked = {"mode": mode, "container": container, "material": material, "model": model, "n": n,
                 "threshold": threshold, "max_iterations": max_iterations, "epochs": epochs,
                 "eval_pours": eval_pours, "eval_seed": eval_seed, "seed": seed, "plan": plan,
                 "rehearse": rehearse, "eval_guard": eval_guard, "no_guard": no_guard,
                 "with_demos": with_demos, "session": session}
        _check_resumed(state.config, folder, {name: asked[name] for name in given(ctx, *asked)})
    else:
        if mode == "batch" and (gradual_only := given(ctx, "threshold", "max_iterations")):
            verb = "apply" if len(gradual_only) > 1 else "applies"
            raise GsspError(f"{' and '.join(map(flag, gradual_only))} {verb} to --mode gradual: batch practises "
                            "once and fine-tunes once")
        from pourcli.learn import registry

        check_seed(seed)
        check_seed(eval_seed, "--eval-seed")
        lib = load_library()
        lib.container(container), lib.material(material)  # unknown ids fail before a session is made
        demos = tuple(str(sessions.resolve_session(s).resolve()) for s in (with_demos or []))
        config = GsspConfig(
            mode=mode, container=container, material=material, base_model=model or _default_model(),
            n=n if n is not None else DEFAULT_N.get(mode, 10), threshold=threshold,
            max_iterations=max_iterations, epochs=epochs, eval_pours=eval_pours, eval_seed=eval_seed,
            seed=seed, with_demos=demos, guard=not no_guard, scale=resolve_scale_class("sim", scale), plan=plan,
            rehearse=rehearse, eval_guard=eval_guard, twin=check_twin(twin, scale=scale, pours=[(container, material)]),
        ).check()
        config = replace(config, scale=scale_read_by(config.scale, config.twin))  # (the card says the twin's)
        registry.check_models_writable()  # a workspace that cannot take the fine-tuned model fails first
        registry.find_model(config.base_model)  # and so does an unknown model: before a session is made
        gssp.check_rehearsal(config)  # and so does --rehearse without the demos to rehearse
        folder = sessions.resolve_session(session or _stamp("gssp"), create=True)
        state = gssp.start(config, folder)
    _say_calibration_note(state.config.scale, state.config.twin or None)
    if not json:
        c = state.config
        on = f" on twin {c.twin}" if c.twin else ""
        stderr.print(f"GSSP ({c.mode}) of {c.base_model} on {c.container} · {c.material}{on}; "
                     f"session {escape(str(folder))}")
    if _watching(json, no_tui):
        from pourcli.tui import run_with_dashboard

        outcome = run_with_dashboard(GsspJob(str(folder)), gssp_job)
        if isinstance(outcome, Stopped):
            raise _gssp_stopped(outcome.reason, folder)
        state = outcome
    else:
        with _pour_progress() as progress:
            try:
                state = gssp.run(state, folder, _Progress(progress, json))
            except (PourStopped, KeyboardInterrupt) as e:
                progress.stop()
                raise _gssp_stopped(str(e) or "Ctrl-C", folder) from None
    doc = gssp.report(state, folder)
    if json:
        print_json(doc)
        return
    _print_report(doc)


def _check_resumed(config: GsspConfig, folder: Path, asked: dict[str, object]) -> None:
    """GsspError when an option given with --resume contradicts the run stored in `folder`."""
    stored = {"mode": config.mode, "container": config.container, "material": config.material,
              "model": config.base_model, "n": config.n, "threshold": config.threshold,
              "max_iterations": config.max_iterations, "epochs": config.epochs, "eval_pours": config.eval_pours,
              "eval_seed": config.eval_seed, "seed": config.seed, "plan": config.plan, "rehearse": config.rehearse,
              "eval_guard": config.eval_guard, "no_guard": not config.guard,
              "with_demos": sorted(config.with_demos), "session": str(folder.resolve())}
    for name, value in asked.items():
        if name == "with_demos":
            value = sorted(str(sessions.resolve_session(s).resolve()) for s in value or [])
        elif name == "session":
            value = str(_folder_if_any(value))
        if value != stored[name]:
            raise GsspError(f"{flag(name)} {_shown(value)} contradicts the run being resumed "
                            f"({_shown(stored[name])}): drop it, or start another run in a new --session")


def _folder_if_any(session: str) -> Path | str:
    """The folder of session `session` when there is one, else the name as given."""
    try:
        return sessions.resolve_session(session).resolve()
    except sessions.TrialError:
        return session


def _shown(value: object) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, list):
        return ", ".join(value) or "none"
    return str(value)


def _gssp_stopped(reason: str, folder: Path) -> Interrupted:
    """Ctrl-C or SIGTERM during GSSP: everything finished is in the session, and the run resumes there."""
    resume = f"pour gssp --resume {folder.name}"
    return Interrupted(f"stopped ({reason}); continue with: {resume}",
                       {**gssp.report(gssp.resume(folder), folder), "resume": resume})


def _print_report(doc: dict) -> None:
    unit = doc["unit"]
    before, after = doc["before"] or {}, doc["after"] or {}
    stdout.print(f"{doc['container']} · {doc['material']}: {doc['base_model']} -> {doc['new_model']} "
                 f"({doc['mode']}, {doc['plan']} plan)")
    if doc["mode"] == "gradual":
        for it in doc["iterations"]:
            stdout.print(f"  iteration {it['index']}: {it['model']} practised {it['n']} times, mean error "
                         f"{_fmt(it['mean_error'], unit)}" + (f" -> {it['fine_tuned']}" if it["fine_tuned"] else ""))
        verdict = "reached" if doc["converged"] else "not reached"
        if doc["done"] and not doc["converged"]:
            verdict += f"; ending with {doc['new_model']}, whose practices erred least"
        stdout.print(f"  threshold {doc['threshold']:.2f} {unit}: {verdict}")
    for name, ev in (("before", before), ("after ", after)):
        if ev and not ev["n"]:
            stdout.print(f"  {name} ({ev['model']}): not evaluated (--eval-pours 0)")
        elif ev:
            stdout.print(f"  {name} ({ev['model']}): mu_e {_fmt(ev['mu_e'], unit)}, sigma_e "
                         f"{_fmt(ev['sigma_e'], unit)}, n {ev['n']} (scored against the {ev['scored_against']}); "
                         f"{_hangs(ev)}")
    if doc["reduction"] is not None:
        cut = doc["reduction"]
        stdout.print(f"  mu_e cut by {100 * cut:.0f}%" if cut >= 0 else f"  mu_e rose by {-100 * cut:.0f}%")
    stdout.print(f"session: {escape(str(doc['session']))}", style="dim")


def _hangs(counts: dict) -> str:
    return (f"timed out {counts['n_timed_out']}, overshoot guard {counts['n_guard_tripped']}, "
            f"stall guard {counts['n_stall_tripped']}")


# -- pour models -----------------------------------------------------------------------------


def models_cmd(
    json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """The models and their lineage (as the paper's model-relationship figure), ranges and errors."""
    from pourcli.learn import registry

    rows = [(depth, entry, _model_json(entry, registry.model_problem(entry))) for depth, entry in registry.lineage()]
    if json:
        print_json({"models": [{**doc, "depth": depth} for depth, _, doc in rows]})
        return
    if not rows:
        stdout.print("no models yet: train one with `pour train`")
        return
    tree = Tree("models", guide_style="dim")
    nodes: dict[str, Tree] = {}
    for _, entry, doc in rows:
        parent = nodes.get(doc["parent"] or "", tree)
        nodes[entry.id] = parent.add(_model_line(doc))
    stdout.print(tree)


def _model_json(entry, problem: str = "") -> dict:
    """A model's `pour models --json` entry; a broken one (card, weights, values) has "error" instead."""
    card = entry.card
    if card is None or problem:
        return {"id": entry.id, "source": entry.source, "path": str(entry.path), "error": problem or entry.error,
                "parent": card.parent if card is not None else None}
    g = card.gssp
    return {
        "id": entry.id,
        "source": entry.source,
        "path": str(entry.path),
        "parent": card.parent,
        "created_at": card.created_at,
        "gssp": {k: g.get(k) for k in ("mode", "container", "material", "base_model", "iteration", "with_demos")}
        if g else None,
        "evaluated": {"before": g.get("before"), "after": g.get("after")} if g.get("after") else None,
        "evaluation": card.metrics.get("eval"),  # e.g. the shipped model's recorded `pour eval`
        "ranges": card.ranges,
        "training_sessions": [d.get("session") for d in card.training_data],
        "epochs": card.epochs,
        "epochs_run": card.epochs_run,
        "interrupted": bool(card.metrics.get("interrupted")),
    }


def _model_line(doc: dict) -> str:
    if "error" in doc:
        return f"[bold]{doc['id']}[/]  [red]broken: {escape(doc['error'])}[/]"
    parts = [f"[bold]{doc['id']}[/]"]
    g = doc["gssp"]
    if g:
        demos = " + demos" if g.get("with_demos") else ""
        parts.append(f"{g['container']} · {g['material']} ({g['mode']}{demos}, iteration {g['iteration']})")
    else:
        parts.append("trained on " + (", ".join(s for s in doc["training_sessions"] if s) or "?"))
    if doc["interrupted"]:
        parts.append(f"[yellow]interrupted after epoch {doc['epochs_run']}/{doc['epochs']}[/]")
    ev = doc["evaluated"]
    if ev and ev["after"]:
        a, b = ev["after"], ev["before"] or {}
        parts.append(f"μe {_fmt(a['mu_e'], a['unit'])} (was {_fmt(b.get('mu_e'), a['unit'])} with "
                     f"{b.get('model', '?')})")
    elif (e := doc.get("evaluation")) is not None:
        parts.append(f"μe {_fmt(e['mu_e'], e['unit'])} on {e['container']} · {e['material']}")
    r = doc["ranges"]
    if r:
        parts.append("[dim]" + _ranges_text(r) + "[/]")
    return "  ".join(parts)


def _ranges_text(r: dict) -> str:
    def span(key: str, fmt: str) -> str:
        lo, hi = (f"{v:{fmt}}" for v in r[key])
        return f"{lo.removeprefix('-') if float(lo) == 0 else lo}-{hi}"  # no "-0" for a noisy zero

    keys = ("H_mm", "kappa_per_mm", "f_total_g", "f_2pour_g")
    if not all(k in r for k in keys):
        return ""
    return (f"H {span('H_mm', '.0f')} mm, κ {span('kappa_per_mm', '.4f')} /mm, initial {span('f_total_g', '.0f')} g, "
            f"pour {span('f_2pour_g', '.0f')} g")


def _say_calibration_note(scale_class: str | None, twin: str | None) -> None:
    """Once per command: the scale reads raw (no calibration, or one fitted on another scale class)."""
    from pourcli.rig.factory import RigSettings, calibration_note, uncalibrated_note

    settings = RigSettings(scale=scale_class, twin=twin)
    if note := calibration_note(settings) or uncalibrated_note(settings):
        stderr.print(note)
