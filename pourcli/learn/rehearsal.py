"""Rehearsal: demonstrations the base model learned from, mixed into a GSSP fine-tune.

Practice shows the model only the amounts it practised, and only what it already does: what it
does between and beyond them drifts freely during fine-tuning. A model that starts its pours more
slowly the smaller the amount (M0 on the bottles, on an earlier simulator) has that habit relabelled
as correct, and the fine-tuned model extends it past the smallest amount practised until it no
longer starts at all. Demonstrations start every pour, whatever the amount; as many of them as
there are practices keep that in the fine-tuned model. It is asked for (`pour gssp --rehearse`),
not the default: where no pour hangs without it, it costs accuracy (see the README).

The demos are the ones the base model's card lists (`training_data`), read from the workspace;
when none of them is there, `--rehearse` is refused before anything is practised
(`missing_demos`), rather than fine-tuning on the practices alone as if it had rehearsed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pourcli import sessions, workspace
from pourcli.learn.card import ModelCard
from pourcli.sessions import Trial


def demo_files(card: ModelCard) -> list[Path]:
    """The demo trial files of the card's training data that are in the workspace."""
    out = []
    for entry in card.training_data:
        folder = _folder(entry)
        names = entry.get("trials")
        if folder is None or not isinstance(names, list):
            continue
        out += [folder / name for name in names if name.endswith("-demo.h5") and (folder / name).is_file()]
    return out


def missing_demos(card: ModelCard) -> str | None:
    """Why the card's model cannot be rehearsed in this workspace (None when some of its demos are here)."""
    if demo_files(card):
        return None
    listed = [entry.get("session") or entry.get("path") for entry in card.training_data]
    where = f" (session {', '.join(map(str, listed))})" if listed else ""
    how = f"record them with its recipe ({card.recipe[0]})" if card.recipe else "record or copy them here"
    return (f"--rehearse: none of {card.id}'s demonstrations{where} are in this workspace; {how}, "
            "or leave out --rehearse")


def _folder(entry: dict) -> Path | None:
    for candidate in (entry.get("path"), entry.get("session")):
        if not candidate:
            continue
        path = Path(candidate)
        for folder in (path, workspace.home() / path, workspace.sessions_dir() / path.name):
            if folder.is_dir():
                return folder
    return None


def rehearsal_demos(card: ModelCard, n: int, seed: int, exclude: Sequence[Path] = ()) -> list[Trial]:
    """n of the card's demos (all when fewer), a seeded choice; `exclude` are already in the mix."""
    skip = {p.resolve() for p in exclude}
    files = [p for p in demo_files(card) if p.resolve() not in skip]
    if n <= 0 or not files:
        return []
    pick = np.sort(np.random.default_rng([seed, 0xDE305]).permutation(len(files))[:n])
    return [sessions.read_trial(files[k]) for k in pick]
