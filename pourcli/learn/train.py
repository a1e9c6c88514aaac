"""Training and fine-tuning the pouring model (Adam, full batch; the best validation model kept, or
for a fine-tune the mean of its last epochs' weights).

`fit` is the loop; `train_model` (from scratch, on sessions) and `fine_tune` (from a parent
model, its normalization unchanged: GSSP's entry point) turn trials into a saved model.
Ctrl-C during the epochs stops training and keeps the model so far (the best, or the mean so far).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from pourcli import sessions
from pourcli.errors import OperationFailed
from pourcli.learn.adam import Adam
from pourcli.learn.card import ModelCard
from pourcli.learn.dataset import (
    VAL_FRACTION,
    TrialSequence,
    fit_normalization,
    held,
    pad_together,
    split,
    static_ranges,
    trial_sequence,
    unusable_reason,
)
from pourcli.learn.peephole import PouringNet, one_blas_thread
from pourcli.learn.registry import (
    Model,
    ModelIdTaken,
    check_models_writable,
    check_new_model_id,
    load_model,
    next_model_id,
    save_model,
)
from pourcli.policy.lstm import HELD_FEATURES, N_FEATURES, Normalization
from pourcli.sessions import Trial, TrialError

# From scratch: 3e-3, not the paper's 1e-3. Full-batch Adam takes one step per epoch, and at 1e-3 the
# validation loss of the 284 demos was still falling at epoch 2000 (best 1988, 0.063); at 3e-3 it
# levels off (best 1880, 0.053) and the model turns back decisively instead of easing off early and
# under-pouring (red cup, calibrated scale: 5.13 -> 2.26 mL).
SCRATCH_LR = 3e-3
# A fine-tune runs 240 epochs at 3e-3, without early stopping (full-batch Adam: one step an epoch).
# Batch GSSP from M0, 36 practices, seeds 0-2, 15 evaluation pours, truth-scored, mean mu_e at 60 ->
# 120 -> 240 -> 480 epochs: wine 2.47 -> 2.45 -> 2.10 -> 1.62 mL, blue bottle 3.91 -> 3.62 -> 3.74 ->
# 3.47, rice (red cup) 61.0 -> 52.2 -> 39.5 -> 27.7 g, red beans 31.0 -> 28.9 -> 25.8 -> 22.0 g;
# oil 1.28 -> 0.94 (240), syrup 2.45 -> 1.16. Grains need the largest correction of M0 (it pours
# them as water and stops ~25% short), and 60 steps did not make it (these grain figures are from
# before the guard's ticks were weighed down, dataset.GUARD_TICK_WEIGHT: now at 240 rice 3.22 g,
# red beans 16.4 g). 480 would cost the wine
# bottle's GSSP ~16-17 s against 11-13 s (60: 6-9 s), and on today's rig it breaks rice (README,
# "Training": 12.4 g, most pours ended by the stall guard); twice the rate for 60 epochs was no shortcut
# (6e-3: beans 62.9 g, one model never started a pour; 1.2e-2: blue 4.90 mL, wine 3.30). Before,
# 300 at 1e-3 and then 60 at 3e-3 (which matched it in a fifth of the time on an earlier rig). The
# validation loss of a few practices says little about how a model pours, hence a fixed count: 40
# epochs at 3e-3 once kept a model of epoch 28 that poured worse than M0, and at 1e-3 a patience of
# 30 stopped a blue bottle's fine-tune with the model of epoch 1. `TrainConfig.patience` keeps
# early stopping available.
FINE_TUNE_LR = 3e-3
# A fine-tune's model is the mean of the weights after each of its last half of epochs (stochastic
# weight averaging, Izmailov et al. 2018), not the epoch with the best validation loss: a few
# practices' validation loss picks among epochs that pour differently (seed to seed the blue
# bottle's models ended 4.0-7.9 mL apart). Batch GSSP, wine and blue bottle, seeds 0-2, eval seeds
# 0 and 1, truth-scored, 60 epochs then: mean mu_e wine 2.69 -> 2.17 and 2.25 -> 1.89 mL, blue 6.08 ->
# 3.60 and 6.22 -> 4.65 mL (README, "Training").
FINE_TUNE_AVERAGED_FRACTION = 0.5
FINE_TUNE_EPOCHS = 240  # GSSP's and `pour train --from`'s default
FINE_TUNE_PATIENCE = 0  # never stop early
# Warming the step up over the first 50 epochs (Adam's first steps move every weight by ~lr) was
# measured and left out: it helped on rice (36 practices: 32.5 -> 16.3 g instead of 24.5) but the
# validation loss of a gradual fine-tune (2 of 10 practices) then picked a near-copy of the parent at
# epoch 1 round after round, and the blue bottle no longer converged in 6 iterations (3 without).

RENUMBER_ATTEMPTS = 10  # ids tried when other processes keep taking the next free one


class TrainingDiverged(OperationFailed):
    """The loss became NaN or infinite: nothing is saved (exit code 1)."""


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 2000  # at most
    lr: float | None = None  # None: SCRATCH_LR from scratch, FINE_TUNE_LR from a parent's weights
    seed: int = 0
    hidden_size: int = 16
    dropout: float = 0.5
    val_fraction: float = VAL_FRACTION
    # torch's threads: one. The compiled step loops do not use them (a large pass runs as two column groups
    # on threads of its own: peephole.column_groups), and on a busy 2-core machine a second torch thread
    # made the whole-sequence ops several times slower (bench/bench_lstm.py --threads 2).
    threads: int = 1
    # Stop once the validation loss has not improved for this many epochs; 0: never.
    # None: the default of training from scratch (never) or of a fine-tune (FINE_TUNE_PATIENCE).
    patience: int | None = None
    # The model is the mean of the weights after each of the last this many epochs; 0: the epoch with
    # the best validation loss. None: 0 from scratch, a fine-tune's FINE_TUNE_AVERAGED_FRACTION of `epochs`.
    # The window is counted back from `epochs`: a run stopped early (patience) or by Ctrl-C averages the
    # window's epochs it ran, and one stopped before the window keeps its best validation epoch.
    average_last: int | None = None

    def resolved(self, fine_tune: bool) -> TrainConfig:
        """The config with the defaults of a fine-tune or of training from scratch filled in."""
        lr = self.lr if self.lr is not None else FINE_TUNE_LR if fine_tune else SCRATCH_LR
        patience = self.patience if self.patience is not None else FINE_TUNE_PATIENCE if fine_tune else 0
        average = self.average_last
        if average is None:
            average = math.ceil(FINE_TUNE_AVERAGED_FRACTION * self.epochs) if fine_tune else 0
        return replace(self, lr=lr, patience=patience, average_last=max(0, min(average, self.epochs)))


@dataclass(frozen=True)
class EpochReport:
    epoch: int  # 1-based
    epochs: int
    train_loss: float
    val_loss: float
    best_val_loss: float
    best_epoch: int
    averaged: int = 0  # > 0: the kept model is the mean of this many epochs' weights, this one's included


@dataclass(frozen=True)
class FitResult:
    state_dict: dict[str, torch.Tensor]  # the best validation model, or the mean of the averaged epochs
    best_val_loss: float  # of that model
    best_epoch: int  # the best validation epoch, or the last averaged one
    train_loss_at_best: float
    epochs_run: int
    interrupted: bool
    seconds: float
    averaged_epochs: int = 0  # > 0: the model is the mean of the weights after this many last epochs


@contextmanager
def _training_threads(torch_threads: int) -> Iterator[None]:
    """torch on `torch_threads` and OpenBLAS on one (`peephole.one_blas_thread`), as they were after."""
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, torch_threads))
    try:
        with one_blas_thread():
            yield
    finally:
        torch.set_num_threads(before)


def fit(
    train_seqs: Sequence[TrialSequence],
    val_seqs: Sequence[TrialSequence],
    norm: Normalization,
    config: TrainConfig,
    *,
    init_state: Mapping[str, torch.Tensor | np.ndarray] | None = None,
    on_epoch: Callable[[EpochReport], None] | None = None,
) -> FitResult:
    """Full-batch Adam on the padded, masked training set; keeps the model with the lowest validation
    loss, or with `config.average_last` the mean of the last epochs' weights.

    Starting from `init_state` is a fine-tune (see `TrainConfig.resolved`).
    """
    config = config.resolved(fine_tune=init_state is not None)
    with _training_threads(config.threads):
        torch.manual_seed(config.seed)
        net = PouringNet(config.hidden_size, config.dropout)
        if init_state is not None:
            net.load_state_dict({k: torch.as_tensor(v) for k, v in init_state.items()})
        # One batch for both: a pass of the cell on the weights after epoch k gives epoch k+1's training
        # output (with dropout) and epoch k's validation output (without), for little more than one.
        train_batch, val_batch = pad_together([train_seqs, val_seqs], norm)
        x, lengths = train_batch.x, train_batch.lengths
        opt = Adam(net.parameters(), lr=config.lr)
        best = (math.inf, 0, math.nan)  # (val loss, epoch, train loss)
        # The live tensors (Adam steps them in place), cloned at each better epoch: 0.06 ms against 1.3 ms
        # for a deepcopy of the state dict, as much as the Adam step itself.
        live = net.state_dict()
        best_state = {k: v.clone() for k, v in live.items()}
        epoch, interrupted, start = 0, False, time.perf_counter()  # epoch: Adam steps taken
        train_loss = math.nan  # of the epoch whose validation comes next
        done = 0  # the last epoch validated
        average_after = config.epochs - config.average_last
        # (n, the mean of the weights after the last n validated epochs past average_after): one name,
        # replaced whole, so an interrupt never leaves it half updated
        mean: tuple[int, dict[str, torch.Tensor]] = (0, {})

        def validated(val_loss: float) -> bool:
            """Epoch `epoch` is done and validated (the weights now are its own); True: stop."""
            nonlocal best, best_state, done, mean
            if not (math.isfinite(train_loss) and math.isfinite(val_loss)):
                raise TrainingDiverged(
                    f"training diverged at epoch {epoch} (train loss {train_loss:g}, validation loss "
                    f"{val_loss:g}): no model saved; try a lower learning rate or check the training data")
            if val_loss < best[0]:
                best, best_state = (val_loss, epoch, train_loss), {k: v.clone() for k, v in live.items()}
            averaging = epoch > average_after  # never without averaging (average_after = epochs)
            if on_epoch is not None:
                report = EpochReport(epoch, config.epochs, train_loss, val_loss, best[0], best[1],
                                     mean[0] + 1 if averaging else 0)
                on_epoch(report)
            done = epoch  # once reported (an interrupt in the report leaves it unfinished)
            if averaging:
                n, m = mean
                mean = (n + 1, {k: v.clone() if n == 0 else torch.add(m[k], v - m[k], alpha=1.0 / (n + 1))
                                for k, v in live.items()})
            return bool(config.patience) and epoch - best[1] >= config.patience

        net.train()
        try:
            while True:
                if epoch == config.epochs:  # the last epoch's validation alone
                    with torch.no_grad():
                        validated(float(val_batch.loss(net.forward_pair(x, lengths)[1])))
                    break
                y_train, y_val = net.forward_pair(x, lengths)
                if epoch > 0 and validated(float(val_batch.loss(y_val.detach()))):
                    break  # the validation loss stopped improving
                opt.zero_grad()
                loss = train_batch.loss(y_train)
                loss.backward()
                opt.step()
                train_loss = loss.item()
                epoch += 1
        except KeyboardInterrupt:
            interrupted = True
            if best[1] == 0:
                raise
        n_averaged, averaged = mean
        if not n_averaged:
            return FitResult(best_state, best[0], best[1], best[2], done, interrupted, time.perf_counter() - start)
        net.load_state_dict(averaged)
        try:  # the mean weights' own losses (a Ctrl-C here still keeps them)
            with torch.no_grad():
                y_train, y_val = net.forward_pair(x, lengths)
                mean_train, mean_val = float(train_batch.loss(y_train)), float(val_batch.loss(y_val))
        except KeyboardInterrupt:
            interrupted, mean_train, mean_val = True, math.nan, math.nan
        return FitResult(averaged, mean_val, done, mean_train, done, interrupted, time.perf_counter() - start,
                         n_averaged)


def usable_trials(trials: Sequence[Trial]) -> tuple[list[Trial], list[str]]:
    """The trials that can train a model, and a note for each one left out."""
    kept, skipped = [], []
    for t in trials:
        reason = unusable_reason(t)
        if reason is None:
            kept.append(t)
        else:
            skipped.append(f"{t.path.name if t.path else 'trial'}: {reason}")
    return kept, skipped


def provenance(trials: Sequence[Trial]) -> list[dict]:
    """Training data for the card: per session folder, the trial files used and a hash of their bytes."""
    groups: dict[str, list[Trial]] = {}
    for t in trials:
        groups.setdefault(str(t.path.parent) if t.path else "", []).append(t)
    out = []
    for folder, group in groups.items():
        digest = hashlib.sha256()
        names = []
        for t in sorted(group, key=lambda t: t.path.name if t.path else ""):
            if t.path is not None:
                names.append(t.path.name)
                digest.update(t.path.name.encode())
                digest.update(t.path.read_bytes())
            else:  # an in-memory trial: hash what training reads from it
                seq = trial_sequence(t)
                digest.update(seq.x.tobytes())
        entry = {
            "session": Path(folder).name if folder else None,
            "path": folder or None,
            "trials": names or len(group),
        }
        out.append({**entry, "sha256": digest.hexdigest()})
    return out


@dataclass(frozen=True)
class Trained:
    model_id: str
    path: Path
    card: ModelCard
    skipped: list[str]
    # What the trials used were poured with and on: where to measure how the model pours
    pairs: tuple[tuple[str, str], ...] = ()  # (container, material)
    rigs: tuple[str, ...] = ()
    scales: tuple[str, ...] = ()  # the simulated scale classes ("" for none recorded)
    twins: tuple[str, ...] = ()  # the twins ("" for the default simulator)


def _unique(trials: Sequence[Trial]) -> list[Trial]:
    """Each trial file once (the same session named twice would put its trials in training and validation)."""
    seen: set[Path] = set()
    out = []
    for t in trials:
        key = t.path.resolve() if t.path is not None else None
        if key is None or key not in seen:
            out.append(t)
            if key is not None:
                seen.add(key)
    return out


def _fine_tune_ranges(parent: dict[str, list[float]], practised: dict[str, list[float]]) -> dict[str, list[float]]:
    """The parent's ranges for the container features it holds, the amounts to pour merged.

    A fine-tune learns on what the policy saw when it poured the practices: the container held as
    the parent held it. Taught the wine bottle as it is instead (H 300 mm against 90-180), the
    network had to learn a new input from its own extrapolation: batch GSSP kept less of the gain
    (default rig, eval seed 0: wine 8.55 -> 6.08 mL instead of 5.66, blue bottle with 54 practices
    18.40 -> 10.12 instead of 8.22) and was still improving at epoch 300 (held: best ~110-120).
    """
    out = {}
    for k, span in practised.items():
        if k not in parent:
            out[k] = span
        elif k in HELD_FEATURES:
            out[k] = parent[k]
        else:
            out[k] = [min(parent[k][0], span[0]), max(parent[k][1], span[1])]
    return out


def _train_and_save(
    trials: Sequence[Trial],
    *,
    model_id: str | None,
    config: TrainConfig,
    parent: Model | None,
    on_epoch: Callable[[EpochReport], None] | None,
    gssp: dict | None = None,
    renumber: bool = False,
) -> Trained:
    numbered = renumber or not model_id  # the id is the next free one, not the user's choice
    try:
        model_id = check_new_model_id(model_id) if model_id else next_model_id()
    except ModelIdTaken:
        if not renumber:
            raise
        model_id = next_model_id()  # taken since it was planned (another run in this workspace saved it)
    check_models_writable()  # before the epochs: the model must have somewhere to go
    kept, skipped = usable_trials(_unique(trials))
    if len(kept) < 2:  # (before anything is computed from them)
        why = f" ({len(skipped)} left out, e.g. {skipped[0]})" if skipped else ""
        raise TrialError(f"training needs at least 2 usable trials (one to validate on), got {len(kept)}{why}")
    seqs = [trial_sequence(t) for t in kept]
    ranges = static_ranges(seqs)
    if parent is not None:
        ranges = _fine_tune_ranges(parent.card.ranges, ranges)
        seqs = [held(s, ranges) for s in seqs]
    train_idx, val_idx = split(len(seqs), config.seed, config.val_fraction)
    train_seqs, val_seqs = [seqs[k] for k in train_idx], [seqs[k] for k in val_idx]
    if parent is None:
        norm, init_state = fit_normalization(train_seqs), None
    else:  # fine-tuning keeps the parent's input/output scaling, so its weights keep their meaning
        norm, init_state = parent.card.normalization, parent.state_dict
        config = replace(config, hidden_size=parent.card.hidden_size, dropout=parent.card.dropout)
    config = config.resolved(fine_tune=parent is not None)
    result = fit(train_seqs, val_seqs, norm, config, init_state=init_state, on_epoch=on_epoch)
    card = ModelCard(
        id=model_id,
        normalization=norm,
        hidden_size=config.hidden_size,
        dropout=config.dropout,
        ranges=ranges,
        training_data=provenance(kept),
        epochs=config.epochs,
        epochs_run=result.epochs_run,
        best_epoch=result.best_epoch,
        best_val_loss=result.best_val_loss,
        metrics={
            "n_train": len(train_seqs),
            "n_val": len(val_seqs),
            "train_loss_at_best": result.train_loss_at_best,
            # the loss is in normalized units: back to deg/s for a readable figure
            "val_rms_omega_error_deg_s": math.sqrt(result.best_val_loss) * norm.y_std,
            "interrupted": result.interrupted,
            "train_seconds": round(result.seconds, 2),
            "lr": config.lr,
            "patience": config.patience,
            "averaged_epochs": result.averaged_epochs,
        },
        parent=parent.id if parent else None,
        created_at=sessions.now_iso(),
        seed=config.seed,
        gssp=dict(gssp or {}),
    )
    if numbered:
        card, path = _save_numbered(card, result.state_dict)
    else:
        path = save_model(card, result.state_dict)
    return Trained(card.id, path, card, skipped, pairs=tuple(dict.fromkeys((t.container, t.material) for t in kept)),
                   rigs=tuple(dict.fromkeys(t.rig for t in kept)),
                   scales=tuple(dict.fromkeys(str(t.extra.get("scale", "")) for t in kept)),
                   twins=tuple(dict.fromkeys(str(t.extra.get("twin", "")) for t in kept)))


def _save_numbered(card: ModelCard, state: Mapping[str, torch.Tensor]) -> tuple[ModelCard, Path]:
    """Save under the card's id, or, when another process took it during the epochs, the next free one.

    (Two trainings in one workspace both number their model when they start.) Returns the card saved.
    """
    for _ in range(RENUMBER_ATTEMPTS - 1):
        try:
            return card, save_model(card, state)
        except ModelIdTaken:
            card = replace(card, id=next_model_id())
    return card, save_model(card, state)


def train_model(
    session_paths: Sequence[Path],
    *,
    kinds: Sequence[str] = ("demo",),
    model_id: str | None = None,
    config: TrainConfig = TrainConfig(),
    parent_id: str | None = None,
    on_epoch: Callable[[EpochReport], None] | None = None,
    strict: bool = False,
) -> Trained:
    """Train on the sessions' trials of the given kinds; from scratch, or from `parent_id`'s weights.

    A trial file that cannot be read is skipped (and named in `Trained.skipped`), or with `strict`
    refused before anything is trained.
    """
    trials, unreadable = [], []
    for p in dict.fromkeys(Path(p).resolve() for p in session_paths):  # `train good good` = `train good`
        readable, bad = sessions.readable_trials(p)
        trials += [t for t in readable if t.kind in kinds]
        unreadable += bad
    if strict and unreadable:
        raise TrialError(f"{unreadable[0].reason} (--strict: {len(unreadable)} unreadable trial file(s))")
    if not trials:
        names = ", ".join(str(p) for p in session_paths)
        raise TrialError(f"no {'/'.join(kinds)} trials in {names}")
    parent = load_model(parent_id) if parent_id else None
    trained = _train_and_save(trials, model_id=model_id, config=config, parent=parent, on_epoch=on_epoch)
    return replace(trained, skipped=[f"{u.path.name}: unreadable ({u.reason})" for u in unreadable] + trained.skipped)


def warm_up() -> None:
    """Load what a fine-tune needs before it starts: this module's imports (torch) and the compiled
    step loops, which numba reads from its cache on their first call in a process (together ~2 s).
    GSSP calls it while its practices pour in the worker processes, instead of after them."""
    net = PouringNet(hidden_size=2)
    y_train, y_val = net.forward_pair(torch.zeros(2, 1, N_FEATURES), [2])
    (y_train.sum() + y_val.sum()).backward()


def fine_tune(
    parent_id: str,
    trials: Sequence[Trial],
    *,
    model_id: str | None = None,
    config: TrainConfig = TrainConfig(),
    on_epoch: Callable[[EpochReport], None] | None = None,
    gssp: dict | None = None,
    renumber: bool = False,
) -> Trained:
    """GSSP's fine-tuning: start from `parent_id` (weights and normalization), train on `trials`.

    `gssp` is the practice provenance written into the card (see `ModelCard.gssp`). With `renumber`,
    `model_id` is only the id planned: if another process saves a model under it during the epochs,
    this one takes the next free id (`Trained.model_id` says which).
    """
    return _train_and_save(
        trials, model_id=model_id, config=config, parent=load_model(parent_id), on_epoch=on_epoch, gssp=gssp,
        renumber=renumber,
    )
