"""Which amounts to practise next: the paper's random draw, or an active plan.

Fine-tuning learns from what a practice *produced* (f_2pour = the poured amount), so what the
practices teach covers the (initial, poured) plane, not the (initial, target) plane they were
asked in. A model that overshoots by 30 mL on a bottle never produces the small amounts of the
evaluation range when asked for them at random, and the fine-tuned model has to extrapolate
there (the pours it then leaves hanging are exactly those).

The active plan picks one requirement at a time, from the practices so far:

1. It looks for the point of the requirement range, read as (initial, outcome), that is farthest
   from every outcome already produced (and from every requirement that gave none), weighted by
   the error the model made near there: `priority = gap * (0.5 + local error / mean error)`.
2. It asks for that outcome minus the error the model made near there, so that the practice is
   expected to land on it.

Errors are local kernel averages over earlier practices (older iterations, poured by older
models, count half per iteration of age). Everything is seeded per practice, so a plan is
deterministic and a resumed run plans exactly what the first one would have.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pourcli.containers import Container, Material
from pourcli.evaluate import FILL_RANGE, MIN_TARGET, TARGET_RANGE
from pourcli.pouring import Amounts

PLANS = ("random", "active")
DEFAULT_PLAN = "random"  # the paper's; see the README for the measured comparison
CANDIDATES = 256  # points of the range scored per pick
BANDWIDTH = 0.2  # of the kernel averages, in units of the range's sides
PRIOR_WEIGHT = 0.3  # pseudo-practice at the mean error: far from any practice, the mean is the guess
AGE_DECAY = 0.5  # an error made by the model of one iteration earlier counts this much


@dataclass(frozen=True)
class Practised:
    """An earlier practice as the planner sees it (amounts in the material's unit)."""

    initial: float
    target: float
    poured: float  # NaN when the pour gave no result
    usable: bool  # finished normally: fine-tuning learns from it
    age: int = 0  # iterations since it was poured (0: by the model practising now)


class _Result(Protocol):
    initial: float
    target: float
    poured: float
    status: object  # "ok" when the pour finished normally


def practised(results: Iterable[_Result], age: int = 0) -> list[Practised]:
    """Finished practices (pour results) as the planner sees them; `age` as in `Practised`."""
    return [Practised(r.initial, r.target, r.poured, str(r.status) == "ok" and math.isfinite(r.poured), age)
            for r in results]


@dataclass(frozen=True)
class RequirementRange:
    """Initial amounts in [initial_lo, initial_hi]; targets a fraction of the initial amount."""

    initial_lo: float
    initial_hi: float
    fraction_lo: float
    fraction_hi: float
    min_target: float

    def to_unit(self, initial: float, amount: float) -> tuple[float, float]:
        """(initial, amount) as coordinates in which the range is the unit square."""
        u = (initial - self.initial_lo) / (self.initial_hi - self.initial_lo)
        v = (amount / initial - self.fraction_lo) / (self.fraction_hi - self.fraction_lo)
        return u, v

    def from_unit(self, u: float, v: float) -> tuple[float, float]:
        initial = self.initial_lo + u * (self.initial_hi - self.initial_lo)
        return initial, initial * (self.fraction_lo + v * (self.fraction_hi - self.fraction_lo))


def requirement_range(container: Container, material: Material) -> RequirementRange:
    """The range `pour eval` and the random plan draw from (see `evaluate.draw_amounts`)."""
    capacity = container.capacity_ml * (material.density_g_per_ml if material.is_granular else 1.0)
    return RequirementRange(FILL_RANGE[0] * capacity, FILL_RANGE[1] * capacity, *TARGET_RANGE, MIN_TARGET)


def next_active(span: RequirementRange, history: Sequence[Practised], *, seed: int, index: int) -> Amounts:
    """The next requirement of the active plan; `index` numbers the practices of the run (0, 1, ...)."""
    rng = np.random.default_rng([seed, index, 0x51A7])
    q = rng.uniform(0.0, 1.0, size=(CANDIDATES, 2))  # candidate outcomes, unit coordinates
    asked = np.array([span.to_unit(p.initial, p.target) for p in history]).reshape(-1, 2)
    errors = np.array([_error(p) for p in history])
    weights = np.array([AGE_DECAY ** p.age for p in history])
    covered = [span.to_unit(p.initial, p.poured) if _has_outcome(p) else span.to_unit(p.initial, p.target)
               for p in history]
    gap = _nearest(q, np.array(covered).reshape(-1, 2))
    local_abs = _kernel_mean(q, asked, np.abs(errors), weights)
    mean_abs = float(np.average(np.abs(errors), weights=weights)) if len(history) else 0.0
    priority = gap * (0.5 + local_abs / mean_abs) if mean_abs > 0 else gap
    best = q[int(np.argmax(priority))]
    initial, outcome = span.from_unit(*best)
    signed = float(_kernel_mean(best[None, :], asked, errors, weights)[0])
    return _amounts(initial, outcome - signed, span)


def _error(p: Practised) -> float:
    """poured - target; a pour without a result counts as missing the whole target."""
    return p.poured - p.target if math.isfinite(p.poured) else -p.target


def _has_outcome(p: Practised) -> bool:
    return p.usable and math.isfinite(p.poured)


def _nearest(q: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance of each row of q to the nearest point (1.0, the range's side, when there are none)."""
    if len(points) == 0:
        return np.ones(len(q))
    return np.sqrt(((q[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)).min(axis=1)


def _kernel_mean(q: np.ndarray, points: np.ndarray, values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Gaussian-kernel average of `values` at each row of q, shrunk toward their mean far from any point."""
    if len(points) == 0:
        return np.zeros(len(q))
    mean = float(np.average(values, weights=weights))
    d2 = ((q[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    k = np.exp(-d2 / (2 * BANDWIDTH**2)) * weights[None, :]
    return (k @ values + PRIOR_WEIGHT * mean) / (k.sum(axis=1) + PRIOR_WEIGHT)


def _amounts(initial: float, target: float, span: RequirementRange) -> Amounts:
    """Rounded like the random plan; the target kept above the minimum and below the initial amount."""
    initial = float(np.round(initial))
    target = float(np.round(min(max(target, span.min_target), 0.95 * initial)))
    return Amounts(initial, target)
