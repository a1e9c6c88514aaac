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

import math
from collections import deque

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
# Below this many ticks the start of the series is inside the filters' reach: use scipy itself.
_WARMUP = 2 * RADIUS + MEDIAN_SIZE


def _reflected(n: int, reach: int) -> np.ndarray:
    """Indices of x[-reach .. n-1+reach] under scipy's "reflect" extension (d c b a | a b c d | d c b a),
    repeated for a series shorter than the reach."""
    i = np.arange(-reach, n + reach) % (2 * n)
    return np.where(i < n, i, 2 * n - 1 - i)


_GAUSSIAN = _gaussian_weights()


def _short_filter(ticks: np.ndarray) -> float:
    """gaussian_filter1d(median_filter(ticks, size=5), sigma=2)[-1], as scipy.ndimage computes it."""
    n = len(ticks)
    half = MEDIAN_SIZE // 2
    windows = ticks[_reflected(n, half)][np.arange(n)[:, None] + np.arange(MEDIAN_SIZE)]
    medians = np.median(windows, axis=1)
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
        self._ticks: deque[float] = deque(maxlen=_WARMUP)
        self._medians: deque[float] = deque(maxlen=RADIUS - 1)  # final medians m[t-8..t-2]
        self._n = 0

    def update(self, tick: float) -> float:
        self._ticks.append(float(tick))
        self._n += 1
        x = self._ticks
        if self._n >= MEDIAN_SIZE:
            # m[t-2] is final once x[t] is known: median of x[t-4..t].
            self._medians.append(_nan_median5(x[-5], x[-4], x[-3], x[-2], x[-1]))
        if self._n < _WARMUP:
            return _short_filter(np.array(x))
        # The two edge medians see the end reflected: x[t+1] = x[t], x[t+2] = x[t-1].
        m_t = _median5(x[-3], x[-2], x[-1], x[-1], x[-2])
        m_t1 = _median5(x[-4], x[-3], x[-2], x[-1], x[-1])
        w = _FOLDED
        acc = w[0] * m_t + w[1] * m_t1
        for k, m in enumerate(reversed(self._medians), start=2):  # m[t-k], k = 2..RADIUS
            acc += w[k] * m
        return acc


def _median5(a: float, b: float, c: float, d: float, e: float) -> float:
    return sorted((a, b, c, d, e))[2]


def _nan_median5(a: float, b: float, c: float, d: float, e: float) -> float:
    """np.median of five values (NaN if one is NaN), ~30x faster than np.median on so few."""
    if math.isnan(a) or math.isnan(b) or math.isnan(c) or math.isnan(d) or math.isnan(e):
        return math.nan
    return _median5(a, b, c, d, e)


def tick_mean(samples: np.ndarray, hold: float) -> float:
    """One tick's value from the raw samples that arrived during it (see module docstring)."""
    n = len(samples)
    # samples.mean()'s value for float64 samples (the same pairwise sum, the same count), ~4x faster
    return float(np.add.reduce(samples)) / n if n else hold
