"""The simulated scale under the receiving container: a force sensor sampled at 1 kHz.

Model (research notes, section 5, "Simulated scale"; the paper's ATI Mini40 test):
1. The platform is a second-order system (natural frequency `natural_hz`, damping `damping`)
   driven by the load in grams-force (mass on it plus the stream's impact), discretized exactly
   (zero-order hold) at the sample rate, so a sudden load rings briefly.
2. ~1% quadratic nonlinearity, y = x (1 + n x / FS): the paper saw 0.01 lbf at 1 lbf.
3. Drift: a per-seed linear rate plus a random walk (a few g over 300 s together with 2.).
4. White noise, then quantization to `resolution_g`.
The samples are "raw grams": an uncalibrated reading; `pour calibrate` fits raw -> grams.
Samples are processed in vectorized chunks (scipy.signal.lfilter carries the platform state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete, lfilter, lfilter_zi


@dataclass(frozen=True)
class ScaleSpec:
    rate_hz: float = 1000.0
    natural_hz: float = 15.0
    damping: float = 0.35
    nonlinearity: float = 0.01  # fraction of the reading at full scale
    full_scale_g: float = 453.6  # 1 lbf
    drift_g_s: float = 0.005  # bound of the per-seed linear drift rate
    drift_walk_g_sqrt_s: float = 0.04  # random-walk drift intensity
    noise_g: float = 0.3  # white noise (1 sigma)
    resolution_g: float = 0.05


class SimScale:
    """Turns the true load (grams-force, one value per sample) into raw readings."""

    def __init__(self, spec: ScaleSpec, rng: np.random.Generator, load_g: float) -> None:
        self.spec = spec
        # Separate streams for the walk and the noise, so readings do not depend on how reads chunk them.
        self._walk_rng, self._noise_rng = rng.spawn(2)
        wn = 2.0 * math.pi * spec.natural_hz
        b, a, _ = cont2discrete(([wn * wn], [1.0, 2.0 * spec.damping * wn, wn * wn]), 1.0 / spec.rate_hz, "zoh")[:3]
        self._b = np.ravel(b)
        self._a = np.ravel(a)
        self._zi = lfilter_zi(self._b, self._a) * load_g  # at rest under the initial load
        self._drift_rate = spec.drift_g_s * float(rng.uniform(-1.0, 1.0))
        self._walk = 0.0
        self._n = 0

    def sample(self, load_g: np.ndarray) -> np.ndarray:
        """Raw readings for consecutive samples of the true load (continues from the last call)."""
        spec = self.spec
        n = len(load_g)
        if n == 0:
            return np.empty(0)
        x, self._zi = lfilter(self._b, self._a, load_g, zi=self._zi)
        x = x * (1.0 + spec.nonlinearity * x / spec.full_scale_g)
        dt = 1.0 / spec.rate_hz
        t = (self._n + 1 + np.arange(n)) * dt
        walk = self._walk + np.cumsum(self._walk_rng.normal(0.0, spec.drift_walk_g_sqrt_s * math.sqrt(dt), n))
        self._walk = float(walk[-1])
        self._n += n
        y = x + self._drift_rate * t + walk + self._noise_rng.normal(0.0, spec.noise_g, n)
        return np.round(y / spec.resolution_g) * spec.resolution_g
