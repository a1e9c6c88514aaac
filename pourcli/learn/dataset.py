"""Trials to training sequences: x(t), the self-supervised targets omega(t), normalization, padding.

Self-supervision (the paper's key step): f_2pour is the trial's actual outcome `poured_g`, never
the intended `target_g`. Only the pour itself is used, ticks [0, pour_ticks) (the loop records
`pour_ticks`: from the pour start until the container is upright again); the settle tail after it
would teach the model to wait at 0 deg.

What omega(t) a trial teaches depends on who moved the container:

- a demonstration: the motion of the container, (theta(t+1) - theta(t)) * 60, as in the paper (a
  hand sends no command);
- a robot pour (practice): the command the loop sent, `omega_cmd_deg_s`. That command, not the
  motion, is what produced the outcome, and it is what the model's output becomes. The motion
  lags the command by the motor's response (2-3 ticks on an MX-64), so a model fine-tuned on the
  motion of its own practices learns to act that much later than it did, at the start and at the
  turn back, and more so with every round of GSSP; at the start, where the container has not
  moved yet, it learns to stand still.

A pour the stall guard ended hovered for the guard's window before it was brought back; those
ticks (no progress, the angle still) are cut out, so the practice teaches turning back where the
flow stopped, not hovering. From the tick a guard took over, the commands are the guard's, not the
policy's: they weigh GUARD_TICK_WEIGHT in the loss, against 1 for the policy's own (see there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pourcli.policy.lstm import N_DYNAMIC, N_FEATURES, Normalization, held_ranges
from pourcli.rate import TICK_HZ
from pourcli.sessions import Trial, TrialError
from pourcli.stall import StallDetector

STATIC_FEATURES = ("f_total_g", "f_2pour_g", "H_mm", "kappa_per_mm")  # their ranges go in the card
VAL_FRACTION = 63 / 284  # the paper's split: 221 training and 63 validation demos
COMMANDED_KINDS = ("practice", "eval")  # robot pours: omega(t) is the command that was sent
# A guard's return (-60 deg/s from a container the policy held still) is no command of the policy's,
# and in full weight it dominated the squared error of the practices it ended: M0 pours grains as
# water, the stall guard ends 9-15 of 15 rice pours, and the fine-tune learnt the guard's returns
# rather than how to pour rice (batch GSSP, red cup, 240 epochs, seeds 0-2, eval seed 0 / 1: rice
# 39.5 / 38.2 g, red beans 25.8 / 27.1). Weighed at 0.05: rice 3.22 / 3.35, beans 16.4 / 12.1 (21.1 /
# 18.3 while the stall guard still cut short a slow tilt on past the furthest angle); at 0.2 (then):
# rice 5.8 / 6.4, beans 26.8 / 26.6. At 0 the model is never taught to finish turning back and
# re-tilts from upright until the timeout (rice: 2 of 15 pours).
GUARD_TICK_WEIGHT = 0.05


@dataclass(frozen=True)
class TrialSequence:
    """One trial as the network sees it: x (T-1, 6) and omega targets (T-1,) in deg/s."""

    x: np.ndarray
    y: np.ndarray
    weight: np.ndarray | None = None  # per tick, in the loss relative to 1 (None: all 1)

    def __len__(self) -> int:
        return len(self.y)


def unusable_reason(trial: Trial) -> str | None:
    """Why a trial cannot train the model, or None when it can."""
    if trial.status != "ok":
        return f"status {trial.status}"
    if not math.isfinite(trial.poured_g) or not math.isfinite(trial.initial_g):
        return "no finite poured_g / initial_g"
    if trial.D_mm <= 0 or not math.isfinite(trial.H_mm):
        return "bad container geometry"
    ticks = trial.pour_tick_count
    if ticks < 2:
        return f"only {ticks} pour ticks"
    if not (np.all(np.isfinite(trial.angle_deg[:ticks])) and np.all(np.isfinite(trial.weight_g[:ticks]))):
        return "non-finite angle or weight"
    return None


def trial_sequence(trial: Trial) -> TrialSequence:
    """x(t) = [theta, f, f_total, f_2pour = poured_g, H, kappa] and omega(t) (see the module doc)."""
    ticks = trial.pour_tick_count
    theta = np.asarray(trial.angle_deg[:ticks], dtype=np.float64)
    f = np.asarray(trial.weight_g[:ticks], dtype=np.float64)
    x = np.empty((ticks - 1, N_FEATURES))
    x[:, 0] = theta[:-1]
    x[:, 1] = f[:-1]
    x[:, 2:] = (trial.initial_g, trial.poured_g, trial.H_mm, 2.0 / trial.D_mm)
    keep = _without_stall(trial, ticks - 1)
    weight = _guard_weights(trial, ticks - 1)
    return TrialSequence(x=x[keep], y=omega_labels(trial, ticks)[keep],
                         weight=None if weight is None else weight[keep])


def omega_labels(trial: Trial, ticks: int) -> np.ndarray:
    """omega(t) for t in [0, ticks - 1): the command sent for a robot pour, else the container's motion."""
    if trial.kind in COMMANDED_KINDS:
        cmd = np.asarray(trial.omega_cmd_deg_s[: ticks - 1], dtype=np.float64)
        if len(cmd) == ticks - 1 and np.all(np.isfinite(cmd)):
            return cmd
    return np.diff(np.asarray(trial.angle_deg[:ticks], dtype=np.float64)) * TICK_HZ


def _without_stall(trial: Trial, n: int) -> np.ndarray:
    """Mask of the ticks to train on: all but the stall guard's hover window before it tripped."""
    keep = np.ones(n, dtype=bool)
    if math.isfinite(trial.stall_tripped_s):
        trip = round(trial.stall_tripped_s * TICK_HZ)
        weight_at_trip = float(trial.weight_g[min(trip, n)])  # what the detector saw when it tripped
        window = round(StallDetector(trial.target_g).window_for(weight_at_trip) * TICK_HZ)
        keep[max(1, trip - window): min(trip, n)] = False
    return keep


def _guard_weights(trial: Trial, n: int) -> np.ndarray | None:
    """Loss weights of the ticks: GUARD_TICK_WEIGHT from the first a guard commanded; None if none did."""
    trips = [t for t in (trial.stall_tripped_s, trial.guard_tripped_s) if math.isfinite(t)]
    if not trips:
        return None
    weight = np.ones(n)
    weight[min(round(min(trips) * TICK_HZ), n):] = GUARD_TICK_WEIGHT
    return weight


def held(seq: TrialSequence, ranges: dict[str, list[float]]) -> TrialSequence:
    """The sequence with the container's description held to `ranges`, as the policy holds it."""
    lo, hi = held_ranges(ranges)
    x = seq.x.copy()
    x[:, N_DYNAMIC:] = np.clip(x[:, N_DYNAMIC:], lo, hi)
    return TrialSequence(x=x, y=seq.y, weight=seq.weight)


def fit_normalization(sequences: Sequence[TrialSequence]) -> Normalization:
    """Mean/std over all ticks of the sequences; a constant dimension gets std 1 (one container only)."""
    x = np.concatenate([s.x for s in sequences])
    y = np.concatenate([s.y for s in sequences])
    std = x.std(axis=0)
    std = np.where(std > 1e-9 * np.maximum(1.0, np.abs(x.mean(axis=0))), std, 1.0)
    y_std = float(y.std()) if y.std() > 1e-9 else 1.0
    return Normalization(mean=tuple(x.mean(axis=0)), std=tuple(std), y_mean=float(y.mean()), y_std=y_std)


def static_ranges(sequences: Sequence[TrialSequence]) -> dict[str, list[float]]:
    """[min, max] of each static feature over the sequences."""
    static = np.array([s.x[0, 2:] for s in sequences])
    return {name: [float(static[:, k].min()), float(static[:, k].max())] for k, name in enumerate(STATIC_FEATURES)}


def split(n: int, seed: int, val_fraction: float = VAL_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (train, validation) indices; at least one of each (284 -> 221 / 63)."""
    if n < 2:
        raise TrialError(f"training needs at least 2 usable trials (one to validate on), got {n}")
    n_val = min(n - 1, max(1, round(n * val_fraction)))
    order = np.random.default_rng(seed).permutation(n)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


@dataclass(frozen=True)
class PaddedBatch:
    """Normalized, right-padded, time-major tensors, longest sequence first (so the network can
    skip the padding); `weights` turn squared errors into the loss.

    loss = sum(weights * (y_hat - y)^2) = mean over trials of each trial's mean squared error (a
    weighted mean where a guard took over: `TrialSequence.weight`).
    """

    x: torch.Tensor  # (T, N, 6)
    y: torch.Tensor  # (T, N)
    weights: torch.Tensor  # (T, N): 1 / (len_i * N) on valid ticks (or w_t / (sum w * N)), 0 on padding
    lengths: tuple[int, ...]  # per column, non-increasing

    def loss(self, y_hat: torch.Tensor) -> torch.Tensor:
        return (self.weights * (y_hat - self.y) ** 2).sum()


def pad(sequences: Sequence[TrialSequence], norm: Normalization, dtype: torch.dtype = torch.float32) -> PaddedBatch:
    return pad_together([sequences], norm, dtype)[0]


def pad_together(
    groups: Sequence[Sequence[TrialSequence]], norm: Normalization, dtype: torch.dtype = torch.float32
) -> list[PaddedBatch]:
    """The groups' sequences in one padded batch, and per group a PaddedBatch of it whose weights
    cover only the group's own columns (its loss is the mean over its own trials)."""
    tagged = sorted(((s, g) for g, seqs in enumerate(groups) for s in seqs), key=lambda p: len(p[0]), reverse=True)
    n, steps = len(tagged), len(tagged[0][0])  # sorted stably, longest first
    mean, std = np.asarray(norm.mean), np.asarray(norm.std)
    x = np.zeros((steps, n, N_FEATURES))
    y = np.zeros((steps, n))
    weights = np.zeros((len(groups), steps, n))
    for k, (s, g) in enumerate(tagged):
        x[: len(s), k] = (s.x - mean) / std
        y[: len(s), k] = (s.y - norm.y_mean) / norm.y_std
        if s.weight is None:
            weights[g, : len(s), k] = 1.0 / (len(s) * len(groups[g]))
        else:
            weights[g, : len(s), k] = s.weight / (s.weight.sum() * len(groups[g]))
    x_t, y_t = torch.from_numpy(x).to(dtype), torch.from_numpy(y).to(dtype)
    lengths = tuple(len(s) for s, _ in tagged)
    return [PaddedBatch(x_t, y_t, torch.from_numpy(w).to(dtype), lengths) for w in weights]
