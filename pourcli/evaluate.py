"""Evaluation as in the paper: 15 pours per container/material, mu_e and sigma_e, scatter plots.

The amounts of every pour (initial > target) are drawn from the seed and the container and
material only, so every model and policy compared sees exactly the same set, as the paper
does for a fair comparison. mu_e and sigma_e are the mean and standard deviation of the
absolute error |poured - target|, in mL for liquids and g for grains.

On the simulated rig "poured" is the truth, the mass that really landed in the receiver: the
scale is an instrument with its own delay and noise, and a figure read by the very scale the
policy trained on would flatter it. The scale's reading is scored beside it (`mu_e_scale`,
`sigma_e_scale`). On hardware the scale is the only measurement, and both are its figure.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pourcli import sessions
from pourcli.containers import Container, Material, capacity_in_unit
from pourcli.control import LoopConfig
from pourcli.policy.base import Policy
from pourcli.pouring import Amounts, PourResult, hang_counts, pour_amounts
from pourcli.rig.factory import RigSettings

FILL_RANGE = (0.45, 0.9)  # initial amount, fraction of the container's capacity
TARGET_RANGE = (0.15, 0.7)  # target, fraction of the initial amount
MIN_TARGET = 20.0  # mL or g
MAX_POURS = 1000  # pours per case (and practices per round): more is a typo, and its plan would not fit in memory


@dataclass
class EvalRow:
    container: str
    material: str
    label: str  # the model id or the baseline's name
    unit: str
    pours: list[PourResult] = field(default_factory=list)

    @property
    def scored_against(self) -> str:
        """What the errors are scored against: "truth" on the simulated rig, else "scale"."""
        return "truth" if any(not math.isnan(p.true_poured) for p in self.pours) else "scale"

    @property
    def abs_errors(self) -> np.ndarray:
        """|actual - target| of the pours with a result: against the truth where known."""
        return _abs_errors([p.actual for p in self.pours], [p.target for p in self.pours])

    @property
    def abs_errors_scale(self) -> np.ndarray:
        """|poured - target| as read by the scale."""
        return _abs_errors([p.poured for p in self.pours], [p.target for p in self.pours])

    @property
    def mu_e(self) -> float:
        return _mean(self.abs_errors)

    @property
    def sigma_e(self) -> float:
        return _sd(self.abs_errors)

    @property
    def mu_e_scale(self) -> float:
        return _mean(self.abs_errors_scale)

    @property
    def sigma_e_scale(self) -> float:
        return _sd(self.abs_errors_scale)

    @property
    def mean_duration_s(self) -> float:
        return float(np.mean([p.duration_s for p in self.pours])) if self.pours else math.nan

    def to_json(self) -> dict:
        return {
            "container": self.container,
            "material": self.material,
            "policy": self.label,
            "unit": self.unit,
            "n": len(self.pours),
            "scored_against": self.scored_against,
            "mu_e": _r(self.mu_e),
            "sigma_e": _r(self.sigma_e),
            "mu_e_scale": _r(self.mu_e_scale),
            "sigma_e_scale": _r(self.sigma_e_scale),
            "mean_duration_s": _r(self.mean_duration_s),
            "n_not_ok": sum(p.status != "ok" for p in self.pours),
            **hang_counts(self.pours),
            "pours": [
                {"initial": p.initial, "target": p.target, "poured": _r(p.poured), "error": _r(p.error),
                 "true_poured": _r(p.true_poured), "true_error": _r(p.true_error),
                 "duration_s": _r(p.duration_s), "status": p.status, "timed_out": p.timed_out,
                 "guard_tripped": p.guard_tripped, "stall_tripped": p.stall_tripped, "trial": p.trial}
                for p in self.pours
            ],
        }


def _abs_errors(actual: Sequence[float], target: Sequence[float]) -> np.ndarray:
    return np.array([abs(a - t) for a, t in zip(actual, target, strict=True) if not math.isnan(a)])


def _mean(e: np.ndarray) -> float:
    return float(e.mean()) if len(e) else math.nan


def _sd(e: np.ndarray) -> float:
    return float(e.std(ddof=1)) if len(e) > 1 else math.nan


def _r(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 3)


def draw_amounts(container: Container, material: Material, n: int, seed: int) -> list[Amounts]:
    """n random (initial, target) pairs with initial > target, fixed by seed, container and material."""
    key = zlib.crc32(f"{container.id}/{material.id}".encode())
    rng = np.random.default_rng([seed, key])
    capacity = capacity_in_unit(container, material)
    out = []
    for _ in range(n):
        initial = float(np.round(rng.uniform(*FILL_RANGE) * capacity))
        target = float(np.round(max(MIN_TARGET, rng.uniform(*TARGET_RANGE) * initial)))
        out.append(Amounts(initial, target))
    return out


def eval_seeds(seed: int, n: int) -> list[int]:
    """The rig seeds of the n pours of `pour eval --seed SEED` (GSSP's evaluations use the same)."""
    return [seed * 1000 + k for k in range(n)]


Progress = Callable[[str, int, int], None]  # (label, done, total)


def evaluate(
    cases: Sequence[tuple[Container, Material]],
    policies: Sequence[Policy],
    *,
    rig: RigSettings | None = None,
    loop: LoopConfig | None = None,
    pours: int = 15,
    seed: int = 0,
    session: Path,
    on_pour: Progress | None = None,
    rows: list[EvalRow] | None = None,
) -> list[EvalRow]:
    """Pour `pours` times per case and policy (same amounts for all policies); trials go to `session`.

    `rows`: the list to fill (a row is in it from its first pour on), so a caller stopped half-way
    still has what was measured."""
    rows = [] if rows is None else rows
    total = len(cases) * len(policies) * pours
    done = 0
    for container, material in cases:
        amounts = draw_amounts(container, material, pours, seed)
        for policy in policies:
            label = policy.model_id or policy.name
            row = EvalRow(container.id, material.id, label, material.unit)
            rows.append(row)

            def keep(result: PourResult, row: EvalRow = row) -> None:
                nonlocal done
                row.pours.append(result)
                done += 1
                if on_pour is not None:
                    on_pour(f"{row.container} · {row.material} · {row.label}", done, total)

            pour_amounts(policy, container, material, amounts, eval_seeds(seed, pours), session=session, kind="eval",
                         rig=rig, loop=loop, on_pour=keep)
    return rows


def eval_session_name() -> str:
    return "eval-" + sessions.now_iso()[:19].replace(":", "").replace("-", "").replace("T", "-")


def plot(rows: Sequence[EvalRow], path: Path) -> None:
    """Actual-vs-target scatter per container/material with the zero-error line, as in the paper.

    "Actual" is the truth on the simulated rig and the scale's reading on hardware.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys((r.container, r.material) for r in rows))
    cols = min(3, len(cases))
    nrows = math.ceil(len(cases) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 4.0 * nrows), squeeze=False)
    for ax, (container, material) in zip(axes.flat, cases, strict=False):
        case_rows = [r for r in rows if (r.container, r.material) == (container, material)]
        hi = max(max(p.target, p.actual if not math.isnan(p.actual) else 0) for r in case_rows for p in r.pours)
        ax.plot([0, hi * 1.05], [0, hi * 1.05], "k--", lw=1, label="zero error")
        for r in case_rows:
            ax.scatter([p.target for p in r.pours], [p.actual for p in r.pours], s=22,
                       label=f"{r.label}: μe={r.mu_e:.2f}, σe={r.sigma_e:.2f} {r.unit}")
        unit = case_rows[0].unit
        ax.set_title(f"{container} · {material}")
        ax.set_xlabel(f"target ({unit})")
        ax.set_ylabel(f"actual ({unit}, {case_rows[0].scored_against})")
        ax.legend(fontsize=7, loc="upper left")
        ax.set_aspect("equal", adjustable="box")
    for ax in list(axes.flat)[len(cases):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
