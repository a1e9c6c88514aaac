"""`pour train`: train a pouring model on demonstration (or practice) sessions."""

from __future__ import annotations

import shlex
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from pourcli import interrupts, workspace
from pourcli.cli.output import print_json
from pourcli.cli.progress import epoch_progress
from pourcli.errors import BadInput, Interrupted
from pourcli.learn.card import MAX_EPOCHS, ModelCard
from pourcli.learn.registry import check_model_id, update_card
from pourcli.learn.train import FINE_TUNE_EPOCHS, TrainConfig, Trained, train_model
from pourcli.sessions import KINDS, resolve_session
from pourcli.workflow import check_seed


def register(app: typer.Typer) -> None:
    app.command("train")(train)


def train(
    sessions: Annotated[list[str], typer.Argument(help="Sessions to train on, by name or folder path.")],
    epochs: Annotated[int | None, typer.Option(
        min=1, max=MAX_EPOCHS,
        help="Epochs (full passes, Adam at lr 3e-3) [default: 2000; a fine-tune (--from): 240].")] = None,
    out: Annotated[str | None, typer.Option(help="Id of the new model (default: the next free M<k>).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the train/validation split and the initial weights.")] = 0,
    parent: Annotated[
        str | None, typer.Option("--from", help="Fine-tune this model (its weights and normalization).")
    ] = None,
    kind: Annotated[list[str] | None, typer.Option(help="Trial kinds to use (repeatable; default: demo).")] = None,
    strict: Annotated[
        bool, typer.Option("--strict", help="Refuse to train when a trial file cannot be read (default: skip it).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout.")] = False,
) -> None:
    """Train the peephole LSTM on SESSION... and write models/<id>/ (weights.pt, card.json)."""
    kinds = tuple(kind or ("demo",))
    if bad := [k for k in kinds if k not in KINDS]:
        raise BadInput(f"unknown trial kind {bad[0]!r} (known: {', '.join(KINDS)})")
    check_seed(seed)
    if out is not None:
        check_model_id(out)  # (an empty --out would otherwise pick the next free id)
    if epochs is None:
        epochs = FINE_TUNE_EPOCHS if parent else TrainConfig.epochs
    config = TrainConfig(epochs=epochs, seed=seed)
    paths = [resolve_session(s) for s in sessions]
    try:
        with epoch_progress(f"training {out or 'model'}", epochs) as on_epoch:
            trained = train_model(paths, kinds=kinds, model_id=out, config=config, parent_id=parent,
                                  on_epoch=on_epoch, strict=strict)
    except KeyboardInterrupt:
        raise Interrupted("interrupted before the first epoch finished: no model written") from None
    command = ["pour", "train", *sessions, "--epochs", str(epochs), "--out", trained.model_id, "--seed", str(seed)]
    command += ["--from", parent] if parent else []
    command += [arg for k in kinds for arg in ("--kind", k)] if kind else []
    card = replace(trained.card, recipe=[shlex.join(command)])
    update_card(card)
    for note in trained.skipped:
        typer.echo(f"skipped {note}", err=True)
    if (workspace.shipped_models_dir() / trained.model_id).is_dir():
        typer.echo(f"note: this workspace's {trained.model_id} now stands in for the shipped {trained.model_id} "
                   f"(remove {trained.path} to use the shipped one again)", err=True)
    result = {
        "model": trained.model_id,
        "path": str(trained.path),
        "parent": card.parent,
        "n_train": card.metrics["n_train"],
        "n_val": card.metrics["n_val"],
        "n_skipped": len(trained.skipped),
        "epochs": card.epochs,
        "epochs_run": card.epochs_run,
        "best_epoch": card.best_epoch,
        "best_val_loss": card.best_val_loss,
        "averaged_epochs": card.metrics.get("averaged_epochs", 0),
        "val_rms_omega_error_deg_s": card.metrics["val_rms_omega_error_deg_s"],
        "interrupted": card.metrics["interrupted"],
        "train_seconds": card.metrics["train_seconds"],
    }
    if as_json:
        print_json(result)
    else:
        _print_result(trained.model_id, trained.path, card, result)
        if trained.rigs == ("sim",) and not card.metrics["interrupted"]:
            typer.echo(f"how it pours (the validation loss does not say): {_check_command(trained)}", err=True)
    if card.metrics["interrupted"]:
        why = interrupts.MESSAGES[interrupts.received() or "SIGINT"]
        raise Interrupted(f"{why}: training stopped after epoch {card.epochs_run}; {trained.model_id} "
                          f"keeps the model so far")


def _check_command(trained: Trained) -> str:
    """The evaluation of a new model on what it was trained with: each material's containers, on
    the trials' twin or scale class when they share one.

    The validation loss ranks models poorly by how they pour: trained alike on 284 synthetic demos,
    a model of validation loss 0.057 poured the red cup 25-40 mL off, one of 0.076 within 3.6 mL,
    and the shipped M0 (0.053) within 2.3 (README, "Training").
    """
    rig: list[str] = []
    if len(trained.twins) == 1 and trained.twins[0]:
        rig = ["--twin", trained.twins[0]]
    elif trained.twins == ("",) and len(trained.scales) == 1 and trained.scales[0]:
        rig = ["--scale", trained.scales[0]]  # (always: without it eval pours on rig.toml's [sim] scale)
    by_material: dict[str, list[str]] = {}
    for container, material in trained.pairs:
        by_material.setdefault(material, []).append(container)
    commands = []
    for material, containers in by_material.items():
        command = ["pour", "eval", "--model", trained.model_id, "--containers", ",".join(containers)]
        command += ["--materials", material] if material != "water" else []
        commands.append(shlex.join(command + rig))
    return "; ".join(commands)


def _print_result(model_id: str, path: Path, card: ModelCard, result: dict) -> None:
    averaged = card.metrics.get("averaged_epochs", 0)
    stopped = " (interrupted: the model so far)" if card.metrics["interrupted"] else ""
    if averaged:
        which = f"the mean of epochs {card.best_epoch - averaged + 1}-{card.best_epoch}/{card.epochs_run}"
    else:
        which = f"epoch {card.best_epoch}/{card.epochs_run}"
    typer.echo(
        f"model {model_id}{stopped}: {result['n_train']} training / {result['n_val']} validation trials, "
        f"{which}, validation loss {card.best_val_loss:.4f} "
        f"(omega rms error {result['val_rms_omega_error_deg_s']:.2f} deg/s), written to {path}"
    )
