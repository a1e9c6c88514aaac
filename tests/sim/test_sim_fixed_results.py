"""The simulated rig's results, fixed: seeded pours whose outcome the speed work must not move.

The figures were measured on the rig's physics before it was made faster (commit a7ec008, 1/240 s
fluid steps, per-step interpolated 1 kHz loads). Any change to the physics that moves them by more
than `TOLERANCE` is a change of the instrument every headline figure is measured on: re-measure
them only on purpose, and say why in the commit message. (The cups now pour ~0.1% less: their
outflow is taken at the midpoint head, where explicit it poured ~0.1% too much at 1/240 s. The
wine bottle's deep pours were re-measured when its open-mouth stream was capped at the neck's
flooding limit: 75.31 -> 69.62 g of water, 89.31 -> 86.94 g of syrup; and again when a sealed neck's
column was no longer stopped dead by every bubble, nor let past that limit between them: 67.70 g of
water, 83.77 g of syrup; and the syrup once more when a viscous column relaxed at its Poiseuille
rate too: 81.36 g.)
"""

import math

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.rig.sim import SimRig, SimRigConfig
from pourcli.task import PourTask

TICK_S = 1.0 / 60.0
TOLERANCE = 0.005  # relative, on the poured mass and on the last tick's mean reading
POURED_ABS_G = 0.2  # a near-zero pour (rice that barely starts) is compared to this many grams


def bench(t: float) -> float:  # bench/bench_sim.py's velocity law
    return 20.0 if t < 4.0 else -30.0 if t < 6.0 else 0.0


def fast(t: float) -> float:  # a fast tilt and a fast reversal
    return 60.0 if t < 2.0 else -90.0 if t < 3.0 else 0.0


def deep(t: float) -> float:  # far enough for the bottles to glug
    return 25.0 if t < 5.0 else -40.0 if t < 8.0 else 0.0


LAWS = {"bench": (bench, 8.0), "fast": (fast, 6.0), "deep": (deep, 10.0)}

# (container, material, amount, law, scale): (received g, mean of the last tick's raw samples)
FIXED = {
    ("red-cup", "water", 400, "bench", None): (315.0112, 566.2147),
    ("wine-bottle", "water", 600, "bench", None): (0.0, 245.6206),
    ("red-cup", "syrup", 400, "bench", None): (349.4926, 601.5882),
    ("red-cup", "rice", 300, "bench", None): (2.6045, 248.2382),
    ("red-cup", "water", 300, "fast", None): (299.0366, 549.8676),
    ("wine-bottle", "water", 600, "deep", None): (67.6976, 314.2647),
    ("wine-bottle", "syrup", 500, "deep", None): (81.3599, 328.1176),
    ("red-cup", "rice", 300, "deep", None): (253.817, 503.7029),
    ("red-cup", "water", 400, "bench", "lab-balance"): (315.0112, None),
}


def pour(container: str, material: str, amount: float, law: str, scale: str | None):
    lib = load_library()
    m = lib.material(material)
    rig = SimRig(PourTask(lib.container(container), m, m.to_grams(amount), math.nan), seed=0, scale=scale)
    omega, duration = LAWS[law]
    worst = 0.0
    with rig:
        for k in range(1, int(round(duration / TICK_S)) + 1):
            rig.clock.sleep_until(k * TICK_S)
            reading = rig.read()
            t = rig.truth()
            parts = t.source_g + t.film_g + t.in_flight_g + t.received_g + t.spilled_g
            worst = max(worst, abs(rig.task.initial_g - parts))
            rig.command_velocity(omega(k * TICK_S))
    last = float(np.mean(reading.weight_g)) if len(reading.weight_g) else math.nan
    return rig.truth().received_g, last, worst


def test_merged_steps_hardly_change_a_pour():
    """Taking several fluid steps as one where the source allows it is a speed-up, not a change of physics."""
    lib = load_library()
    water = lib.material("water")
    received = []
    for merge in (1, 4):
        rig = SimRig(PourTask(lib.container("red-cup"), water, 400.0, math.nan), seed=0,
                     config=SimRigConfig(merge_steps=merge))
        with rig:
            for k in range(1, 481):
                rig.clock.sleep_until(k * TICK_S)
                rig.read()
                rig.command_velocity(bench(k * TICK_S))
        received.append(rig.truth().received_g)
    assert received[1] == pytest.approx(received[0], rel=2e-4)


@pytest.mark.parametrize("scenario", list(FIXED), ids=lambda s: "/".join(str(x) for x in s if x is not None))
def test_seeded_pours_keep_their_results(scenario):
    poured, last_tick, mass_error = pour(*scenario)
    want_poured, want_last = FIXED[scenario]
    assert poured == pytest.approx(want_poured, rel=TOLERANCE, abs=POURED_ABS_G)
    if want_last is not None:
        assert last_tick == pytest.approx(want_last, rel=TOLERANCE)
    assert mass_error < 0.1  # mass balance, every tick
