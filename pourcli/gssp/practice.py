"""Practices: robot pours with a model to random requirements (initial > target), kind=practice trials.

A practice's `poured_g` is the actual outcome, which fine-tuning uses as f_2pour. Practice amounts
and rig seeds are fixed by the seed and never collide with those of `pour eval`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from pourcli.containers import Container, Material
from pourcli.control import LoopConfig
from pourcli.errors import BadInput
from pourcli.evaluate import draw_amounts
from pourcli.policy.base import Policy
from pourcli.pouring import Amounts, PourResult, Watch, pour_amounts
from pourcli.practice_plan import next_active, practised, requirement_range
from pourcli.rig.factory import RigSettings
from pourcli.workflow import PourRequest, build_task

_PRACTICE_SEED_BASE = 1_000_000  # practice amounts and rig seeds never collide with `pour eval`'s


class GsspError(BadInput):
    """A GSSP or practice request that cannot be carried out (bad input: exit code 2)."""


def practice_amounts(container: Container, material: Material, n: int, seed: int, iteration: int = 1) -> list[Amounts]:
    """n random practice requirements (initial > target), fixed by seed and iteration."""
    return draw_amounts(container, material, n, _PRACTICE_SEED_BASE + 1000 * seed + iteration)


def practice_seed(seed: int, iteration: int, k: int) -> int:
    """The rig seed of practice k of an iteration."""
    return _PRACTICE_SEED_BASE + 100_000 * seed + 1000 * iteration + k


def practice(
    policy: Policy,
    container: Container,
    material: Material,
    amounts: Sequence[Amounts] | int,
    *,
    session: Path,
    seed: int = 0,
    guard: bool = True,
    on_pour: Callable[[PourResult], None] | None = None,
    watch: Watch | None = None,
    realtime: bool = False,
    scale: str | None = None,
    twin: str | None = None,
) -> list[PourResult]:
    """`pour practice`: pour each requirement once as a practice (rig seeds fixed by `seed`).

    `amounts` as a number n: n requirements of the active plan, each chosen from the practices
    before it (`pourcli.practice_plan`). `scale`: the simulated scale's class (None: the rig
    configuration's); `twin`: pour on that twin's rig."""
    rig, loop = RigSettings(realtime=realtime, scale=scale, twin=twin), LoopConfig(guard=guard)
    if not isinstance(amounts, int):
        seeds = [practice_seed(seed, 0, k) for k in range(len(amounts))]
        return pour_amounts(policy, container, material, amounts, seeds, session=session, kind="practice", rig=rig,
                            loop=loop, on_pour=on_pour, watch=watch)
    span, done = requirement_range(container, material), []
    for k in range(amounts):
        a = next_active(span, practised(done), seed=seed, index=k)
        done += pour_amounts(policy, container, material, [a], [practice_seed(seed, 0, k)], session=session,
                             kind="practice", rig=rig, loop=loop, on_pour=on_pour, watch=watch)
    return done


def parse_amounts(text: str, container: Container, material: Material) -> list[Amounts]:
    """`"400:100,300:150"` (initial:target pairs, mL or g) as validated requirements."""
    out = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        try:
            initial, target = (float(v) for v in item.split(":"))
        except ValueError:
            raise GsspError(f"--amounts: {item!r} is not INITIAL:TARGET (e.g. 400:120)") from None
        build_task(PourRequest(target, container.id, material.id, initial),
                   names=(f"--amounts {item}: the target", f"--amounts {item}: the initial amount"))
        out.append(Amounts(initial, target))
    if not out:
        raise GsspError("--amounts: give at least one INITIAL:TARGET pair")
    return out
