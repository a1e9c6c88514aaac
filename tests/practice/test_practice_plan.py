"""The active practice plan: deterministic, inside the range, aimed at gaps in what practice produced."""

from __future__ import annotations

import math

import numpy as np

from pourcli import practice_plan as pp
from pourcli.containers import load_library
from pourcli.evaluate import draw_amounts

SPAN = pp.RequirementRange(initial_lo=400.0, initial_hi=800.0, fraction_lo=0.15, fraction_hi=0.7, min_target=20.0)


def done(initial: float, target: float, error: float, usable: bool = True, age: int = 0) -> pp.Practised:
    return pp.Practised(initial, target, target + error, usable, age)


def grid_history(error: float, skip=lambda u, v: False) -> list[pp.Practised]:
    """Practices whose outcomes lie on a 6 x 6 grid of the range (minus the points `skip` names)."""
    out = []
    for u in np.linspace(0, 1, 6):
        for v in np.linspace(0, 1, 6):
            if not skip(u, v):
                initial, outcome = SPAN.from_unit(u, v)
                out.append(done(initial, outcome - error, error))
    return out


def fill_distance(span: pp.RequirementRange, outcomes: list[tuple[float, float]]) -> float:
    """The largest distance from a point of the range to the nearest outcome (unit coordinates)."""
    g = np.stack(np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41)), axis=-1).reshape(-1, 2)
    p = np.array([span.to_unit(i, o) for i, o in outcomes])
    return float(np.sqrt(((g[:, None] - p[None]) ** 2).sum(-1)).min(1).max())


def test_the_range_is_the_one_eval_draws_from() -> None:
    lib = load_library()
    c, m = lib.container("wine-bottle"), lib.material("water")
    span = pp.requirement_range(c, m)
    for a in draw_amounts(c, m, 50, seed=3):
        u, v = span.to_unit(a.initial, a.target)
        assert -0.01 <= u <= 1.01 and (-0.01 <= v <= 1.01 or a.target == span.min_target)


def test_plans_are_deterministic_per_seed_and_valid() -> None:
    history = [done(500, 150, 25), done(700, 300, -10), done(650, 120, math.nan, usable=False)]
    a = pp.next_active(SPAN, history, seed=4, index=3)
    assert a == pp.next_active(SPAN, history, seed=4, index=3)
    picks = {pp.next_active(SPAN, history, seed=s, index=3) for s in range(8)}
    assert len(picks) > 1
    for p in picks | {pp.next_active(SPAN, [], seed=1, index=0)}:
        assert SPAN.initial_lo - 1 <= p.initial <= SPAN.initial_hi + 1
        assert SPAN.min_target <= p.target < p.initial
        assert p.initial == round(p.initial) and p.target == round(p.target)


def test_it_asks_where_nothing_was_produced_yet() -> None:
    history = grid_history(0.0, skip=lambda u, v: u > 0.55 and v < 0.45)  # a hole: large initial, small outcome
    a = pp.next_active(SPAN, history, seed=0, index=len(history))
    u, v = SPAN.to_unit(a.initial, a.target)
    assert u > 0.55 and v < 0.45


def test_it_asks_below_the_gap_by_the_overshoot_seen_there() -> None:
    history = grid_history(30.0, skip=lambda u, v: u > 0.55 and v < 0.45)  # every practice poured 30 too much
    a = pp.next_active(SPAN, history, seed=0, index=len(history))
    u, v = SPAN.to_unit(a.initial, a.target + 30.0)  # where the practice is expected to land
    assert u > 0.55 and v < 0.45
    flat = pp.next_active(SPAN, grid_history(0.0, skip=lambda u, v: u > 0.55 and v < 0.45), seed=0,
                          index=len(history))
    assert a.target < flat.target


def test_of_two_gaps_it_picks_the_one_where_the_model_erred() -> None:
    def hole(u: float, v: float) -> bool:
        return (u < 0.3 and v < 0.3) or (u > 0.7 and v > 0.7)

    history = grid_history(0.0, skip=hole)
    # large errors next to the upper gap, small ones elsewhere
    history = [done(p.initial, p.target, 40.0 if SPAN.to_unit(p.initial, p.poured)[0] > 0.55
                    and SPAN.to_unit(p.initial, p.poured)[1] > 0.55 else 2.0) for p in history]
    a = pp.next_active(SPAN, history, seed=0, index=len(history))
    u, v = SPAN.to_unit(a.initial, a.target + 40.0)
    assert u > 0.55 and v > 0.55


def test_a_requirement_that_gave_nothing_is_not_asked_again() -> None:
    history = grid_history(0.0, skip=lambda u, v: u > 0.55 and v < 0.45)
    first = pp.next_active(SPAN, history, seed=0, index=len(history))
    failed = [*history, pp.Practised(first.initial, first.target, math.nan, usable=False)]
    second = pp.next_active(SPAN, failed, seed=0, index=len(failed))
    assert np.hypot(*np.subtract(SPAN.to_unit(second.initial, second.target),
                                 SPAN.to_unit(first.initial, first.target))) > 0.1


def test_outcomes_cover_the_range_better_than_random_draws() -> None:
    """A model that overshoots by 25 %: random requirements leave the small outcomes uncovered."""
    def poured(initial: float, target: float) -> float:
        return 1.25 * target

    random_outcomes, active, history = [], [], []
    rng = np.random.default_rng(0)
    for k in range(24):
        initial = rng.uniform(SPAN.initial_lo, SPAN.initial_hi)
        target = max(SPAN.min_target, rng.uniform(SPAN.fraction_lo, SPAN.fraction_hi) * initial)
        random_outcomes.append((initial, poured(initial, target)))
        a = pp.next_active(SPAN, history, seed=0, index=k)
        history.append(pp.Practised(a.initial, a.target, poured(a.initial, a.target), True))
        active.append((a.initial, history[-1].poured))
    assert fill_distance(SPAN, active) < 0.75 * fill_distance(SPAN, random_outcomes)


def test_pour_results_become_the_planners_history() -> None:
    from types import SimpleNamespace as R

    got = pp.practised([R(initial=500, target=100, poured=130.0, status="ok"),
                        R(initial=600, target=90, poured=0.0, status="aborted"),
                        R(initial=600, target=90, poured=math.nan, status="ok")], age=2)
    assert [(p.usable, p.age) for p in got] == [(True, 2), (False, 2), (False, 2)]
    assert got[0] == pp.Practised(500, 100, 130.0, True, 2)
