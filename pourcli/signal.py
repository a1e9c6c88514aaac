"""The weight signal path, identical in training and at run time.

1. `tick_mean`: the raw scale stream brought to the 60 Hz ticks as the **mean of the raw
   samples inside each tick** (t_{k-1}, t_k]; a tick with no sample (a scale slower than
   60 Hz) holds the previous value. The mean is an anti-aliasing downsample: on the simulated
   1 kHz scale it cuts the tick noise ~4x against taking the latest sample.
2. `CausalWeightFilter`: f(t) = gaussian_filter1d(median_filter(ticks[0..t], size=5),
   sigma=2)[-1] with scipy.ndimage defaults (mode "reflect", truncate 4), computed in O(1)
   per tick. Only the last ticks matter because of the reflection at the end, so the
   filter keeps a short history and folds the Gaussian weights over the reflected samples.
   The first ticks, while the start of the series is still within reach, apply the same two
   filters to the whole short history directly (`_short_filter`): scipy itself is only the
   test's reference (importing scipy.ndimage takes ~0.4 s, longer than a simulated pour).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

MEDIAN_SIZE = 5
SIGMA = 2.0
RADIUS = int(4.0 * SIGMA + 0.5)  # scipy's truncate=4.0 -> 8 ticks each side


def _gaussian_weights() -> np.ndarray:
    x = np.arange(-RADIUS, RADIUS + 1, dtype=float)
    w = np.exp(-0.5 * (x / SIGMA) ** 2)
    return w / w.sum()


def _folded_weights() -> np.ndarray:
    """Weights on m[t-k], k = 0..RADIUS, once the reflected m[t+j] = m[t+1-j] are folded in."""
    w = _gaussian_weights()  # w[RADIUS + j] is the weight of m[t+j]
    folded = w[RADIUS::-1].copy()  # m[t-k] directly: w[RADIUS - k]
    folded[: RADIUS] += w[RADIUS + 1 :]  # m[t+j], j = 1..RADIUS, reflects onto m[t+1-j]
    return folded


# As Python floats: the per-tick sum is scalar arithmetic, which numpy scalars slow down ~5x.
_FOLDED = tuple(_folded_weights().tolist())
# Below this many ticks the start of the series is inside the filters' reach: `_short_filter` filters it whole.
_WARMUP = 2 * RADIUS + MEDIAN_SIZE


@functools.cache
def _reflected(n: int, reach: int) -> np.ndarray:
    """Indices of x[-reach .. n-1+reach] under scipy's "reflect" extension (d c b a | a b c d | d c b a),
    repeated for a series shorter than the reach."""
    i = np.arange(-reach, n + reach) % (2 * n)
    return np.where(i < n, i, 2 * n - 1 - i)


_GAUSSIAN = _gaussian_weights()


def _short_filter(ticks: Sequence[float]) -> float:
    """gaussian_filter1d(median_filter(ticks, size=5), sigma=2)[-1], as scipy.ndimage computes it."""
    n = len(ticks)
    padded = [ticks[j] for j in _reflected(n, MEDIAN_SIZE // 2).tolist()]
    # Medians of five as the per-tick filter takes them (np.median's values), cheaper than np.median on so few.
    medians = np.array([_nan_median5(*padded[j:j + MEDIAN_SIZE]) for j in range(n)])
    return float(_GAUSSIAN @ medians[_reflected(n, RADIUS)[n - 1 : n + 2 * RADIUS]])


def offline_filter(ticks: np.ndarray) -> np.ndarray:
    """f(t) for every t, each from ticks[0..t] only (the reference: O(n) per tick)."""
    from scipy.ndimage import gaussian_filter1d, median_filter

    ticks = np.asarray(ticks, dtype=float)
    return np.array(
        [gaussian_filter1d(median_filter(ticks[: t + 1], size=MEDIAN_SIZE), SIGMA)[-1] for t in range(len(ticks))]
    )


class CausalWeightFilter:
    """Median-5 then Gaussian(sigma=2) over the history up to now, O(1) per tick."""

    def __init__(self) -> None:
        self._ticks: deque[float] = deque(maxlen=_WARMUP)  # the whole short history, while warming up
        self._last: deque[float] = deque(maxlen=MEDIAN_SIZE)  # x[t-4..t]
        self._medians: deque[float] = deque(maxlen=RADIUS - 1)  # final medians m[t-8..t-2]
        self._n = 0

    def update(self, tick: float) -> float:
        tick = float(tick)
        self._n += 1
        last = self._last
        last.append(tick)
        if self._n < _WARMUP:
            self._ticks.append(tick)
            if self._n >= MEDIAN_SIZE:
                self._medians.append(_nan_median5(*last))
            return _short_filter(self._ticks)
        # m[t-2] is final once x[t] is known: median of x[t-4..t].
        x4, x3, x2, x1, x0 = last
        self._medians.append(_nan_median5(x4, x3, x2, x1, x0))
        m8, m7, m6, m5, m4, m3, m2 = self._medians
        # The two edge medians see the end reflected, x[t+1] = x[t], x[t+2] = x[t-1]: a value taken
        # twice makes the median of five a clamp. (A NaN among them is also in m[t-2]: the sum is NaN.)
        lo, hi = (x1, x0) if x1 <= x0 else (x0, x1)
        m_t = lo if x2 < lo else hi if x2 > hi else x2  # median of x[t-2], x[t-1], x[t], x[t], x[t-1]
        lo, hi = min(x3, x2, x1), max(x3, x2, x1)
        m_t1 = lo if x0 < lo else hi if x0 > hi else x0  # median of x[t-3], x[t-2], x[t-1], x[t], x[t]
        w0, w1, w2, w3, w4, w5, w6, w7, w8 = _FOLDED
        return w0 * m_t + w1 * m_t1 + w2 * m2 + w3 * m3 + w4 * m4 + w5 * m5 + w6 * m6 + w7 * m7 + w8 * m8


def _nan_median5(a: float, b: float, c: float, d: float, e: float) -> float:
    """np.median of five values (NaN if one is NaN), ~30x faster than np.median on so few."""
    total = a + b + c + d + e
    if total != total and (math.isnan(a) or math.isnan(b) or math.isnan(c) or math.isnan(d) or math.isnan(e)):
        return math.nan  # (a sum of infinities of both signs is NaN too, without a NaN among them)
    return sorted((a, b, c, d, e))[2]


def tick_mean(samples: np.ndarray, hold: float) -> float:
    """One tick's value from the raw samples that arrived during it (see module docstring)."""
    n = len(samples)
    # samples.mean()'s value for float64 samples (the same pairwise sum, the same count), ~4x faster
    return float(np.add.reduce(samples)) / n if n else hold
