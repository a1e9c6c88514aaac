"""How much one 60 Hz read of the simulated scale costs, per scale class, against a bare lfilter call.

Run: .venv/bin/python bench/bench_scale.py
Feeds each class the loads of 8 s of 1 kHz substeps in 60 Hz reads (16-17 loads each, as the rig
does) and prints the cost per read, the same for a bare `scipy.signal.lfilter` call with state on
17 samples (the old scale's core) measured in the same run, and their ratio. Each read is timed on
its own and the cost is the mean over reads of each read's minimum over the repeats: a loaded,
shared machine preempts some reads, and this keeps those out while still counting the rare
expensive read (a new block of noise) at its share.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from pourcli.rig.sim.scale import SCALE_CLASSES, SimScale

POUR_S = 8.0
TICK_S = 1.0 / 60.0
REPEATS = 7


def _reads() -> list[tuple[np.ndarray, float]]:
    """(loads since the last read, time of the read) for POUR_S seconds of 60 Hz reads."""
    out, fed = [], 0
    for k in range(1, int(POUR_S / TICK_S) + 1):
        upto = int(k * TICK_S / 0.001 + 1e-9)
        out.append((np.full(upto - fed, 200.0) + np.linspace(0.0, 1.0, upto - fed), upto * 0.001))
        fed = upto
    return out


def timed_class(name: str, reads: list[tuple[np.ndarray, float]]) -> np.ndarray:
    scale = SimScale(SCALE_CLASSES[name], np.random.default_rng(0), 200.0)
    out = np.zeros(len(reads))
    clock = time.perf_counter
    for i, (loads, now) in enumerate(reads):
        start = clock()
        scale.sample(loads, now)
        out[i] = clock() - start
    return out


def timed_lfilter(reads: list[tuple[np.ndarray, float]]) -> np.ndarray:
    b, a = np.array([0.02, 0.04, 0.02]), np.array([1.0, -1.6, 0.68])
    zi = lfilter_zi(b, a) * 200.0
    out = np.zeros(len(reads))
    clock = time.perf_counter
    for i, (loads, _) in enumerate(reads):
        start = clock()
        _, zi = lfilter(b, a, loads, zi=zi)
        out[i] = clock() - start
    return out


def per_read(timings: list[np.ndarray]) -> float:
    return float(np.mean(np.min(timings, axis=0)))


def main() -> None:
    reads = _reads()
    base = per_read([timed_lfilter(reads) for _ in range(REPEATS)])
    print(f"baseline: a bare lfilter call per read: {1e6 * base:.2f} us")
    for name in SCALE_CLASSES:
        cost = per_read([timed_class(name, reads) for _ in range(REPEATS)])
        print(f"{name:<13} {1e6 * cost:6.2f} us per read  ({cost / base:.2f}x the lfilter call)")


if __name__ == "__main__":
    main()
