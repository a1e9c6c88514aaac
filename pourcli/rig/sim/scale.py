"""The simulated scale under the receiving container, in classes a lab would own.

Every class runs the same chain on the true load (grams-force: mass on the platform plus the
stream's impact), which the rig hands over once per physics substep:

1. The platform: a second-order system (`natural_hz`, `damping`), so a sudden load rings briefly.
2. The instrument's own low-pass: a cascade of first-order lags (`filter_tau_s`). 1 and 2 are one
   linear state-space system, discretized exactly (zero-order hold) at the substep.
3. Conversion at the output rate `rate_hz`: each output is the mean of the filtered signal over
   the last `average_updates` update periods (an integrating converter; an HX711 settles in 4
   conversions). A class as fast as the substep gives one output per substep.
4. The span `gain`, ~`nonlinearity` quadratic error at `full_scale_g`, drift (a per-seed linear
   rate plus a random walk), white noise, quantization to `resolution_g`.
5. Optionally a stability flag, MT-SICS style ("S S" / "S D"): stable while the outputs of the
   last `stability_window_s` span at most `stability_band_g`.
6. The link to the host (`LinkSpec`): wire time of the line at the baud rate, the USB-serial
   adapter's latency timer (FTDI default 16 ms: a short line waits for it), the 1 ms USB frame.
   A sample is stamped when it reaches the host, as the hardware path stamps it
   (`rig/hardware/scale.py`), so readings arrive later than they were measured.

The samples are "raw grams": an uncalibrated reading; `pour calibrate` fits raw -> grams.

Figures and their sources (README.md "Scale classes" has the measured step responses):
- `ft-sensor` (the default; the paper's ATI Mini40 F/T read through a DAQ): sampled at 1 kHz by
  the DAQ, a light 5 ms software low-pass, delivered in USB frames (1 ms) plus ~1 ms of buffering.
  Platform 15 Hz, damping 0.35; ~1% nonlinearity at 1 lbf, as the paper measured (0.01 lbf at
  1 lbf); 0.3 g noise, 0.05 g resolution (ATI F/T catalogue, Mini40 SI-20-1: Fz resolution
  1/100 N ~ 1 g before averaging).
- `lab-balance` (Mettler Toledo MT-SICS over RS-232, `SIR` streaming): ~20 values/s behind the
  balance's digital weighing filter, which takes a few hundred ms to settle in its fast setting
  (MT-SICS reference manual, `SIR` and the "weighing mode/environment" filter settings; balance
  data sheets give 0.2-2.5 s stabilization depending on the filter); 0.01 g readability; the
  stability flag of the `S S`/`S D` replies; a span error of 0.2% until adjusted on site (gravity
  differs by up to 0.5% between places on Earth, which is why balances are adjusted where they
  stand); an 18-character line at 9600 bps (18.75 ms) through an FTDI USB-serial adapter (FTDI
  AN232B-04: latency timer default 16 ms) and 1 ms USB frames.
- `load-cell` and `load-cell-80` (an HX711 24-bit load-cell ADC read by a microcontroller that
  prints one number per line at 115200 bps): 10 or 80 samples/s set by the RATE pin, output
  settling time 400 ms / 50 ms (4 conversions) and input noise 50 / 90 nV rms (Avia
  Semiconductor HX711 data sheet); on a 1 kg kitchen-scale cell that is ~0.15 / 0.27 g; cell
  creep and temperature drift make it drift more than the F/T sensor; the board's nominal
  grams-per-count (from the cell's rated output, whose tolerance is several %) reads 3% low.
"""

from __future__ import annotations

import functools
import math
from bisect import bisect_right
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from pourcli.errors import BadInput

DEFAULT_SCALE_CLASS = "ft-sensor"
_BLOCK = 8192  # outputs per precomputed block of noise, drift and arrival stamps
_MAX_CHUNK = 128  # inputs per state-space block product; longer inputs are taken in pieces


class UnknownScaleClass(BadInput):
    """A scale class that does not exist (bad input: exit code 2)."""


@dataclass(frozen=True)
class LinkSpec:
    """How a sample travels from the scale to the host."""

    line_bytes: int = 0  # characters per sample line on a serial wire (0: no serial wire)
    baud: int = 9600
    latency_timer_s: float = 0.0  # USB-serial adapter: a short line waits for this timer (0: none)
    usb_frame_s: float = 0.001  # full-speed USB: the host polls once per 1 ms frame
    fixed_s: float = 0.0  # other fixed delay (DAQ buffering, the instrument's output stage)

    @property
    def wire_s(self) -> float:
        return self.line_bytes * 10.0 / self.baud  # 8N1: 10 bits per character


@dataclass(frozen=True)
class ScaleSpec:
    name: str = "custom"
    rate_hz: float = 1000.0  # output rate (at most one output per physics substep)
    natural_hz: float = 15.0
    damping: float = 0.35
    filter_tau_s: tuple[float, ...] = ()  # the instrument's low-pass: first-order lags in cascade
    average_updates: int = 1  # an output is the mean over this many update periods
    gain: float = 1.0  # raw grams per gram of load before `pour calibrate` (an unadjusted scale's span error)
    nonlinearity: float = 0.01  # fraction of the reading at full scale
    full_scale_g: float = 453.6  # 1 lbf
    drift_g_s: float = 0.005  # bound of the per-seed linear drift rate
    drift_walk_g_sqrt_s: float = 0.04  # random-walk drift intensity
    noise_g: float = 0.3  # white noise on each output (1 sigma)
    resolution_g: float = 0.05
    stability_band_g: float | None = None  # None: the scale sends no stability flag
    stability_window_s: float = 0.3
    link: LinkSpec = field(default_factory=LinkSpec)


SCALE_CLASSES: dict[str, ScaleSpec] = {
    "ft-sensor": ScaleSpec(
        name="ft-sensor", rate_hz=1000.0, filter_tau_s=(0.005,), link=LinkSpec(fixed_s=0.001),
    ),
    "lab-balance": ScaleSpec(
        name="lab-balance", rate_hz=20.0, natural_hz=15.0, damping=0.35, filter_tau_s=(0.06, 0.06, 0.06),
        gain=1.002, nonlinearity=1e-5, full_scale_g=2200.0, drift_g_s=0.0005, drift_walk_g_sqrt_s=0.003, noise_g=0.01,
        resolution_g=0.01, stability_band_g=0.05, stability_window_s=0.3,
        link=LinkSpec(line_bytes=18, baud=9600, latency_timer_s=0.016),
    ),
    "load-cell": ScaleSpec(
        name="load-cell", rate_hz=10.0, average_updates=4, gain=0.97, nonlinearity=0.0005, full_scale_g=1000.0,
        drift_g_s=0.01, drift_walk_g_sqrt_s=0.1, noise_g=0.15, resolution_g=0.01,
        link=LinkSpec(line_bytes=10, baud=115200, latency_timer_s=0.016),
    ),
    "load-cell-80": ScaleSpec(
        name="load-cell-80", rate_hz=80.0, average_updates=4, gain=0.97, nonlinearity=0.0005, full_scale_g=1000.0,
        drift_g_s=0.01, drift_walk_g_sqrt_s=0.1, noise_g=0.27, resolution_g=0.01,
        link=LinkSpec(line_bytes=10, baud=115200, latency_timer_s=0.016),
    ),
}


def scale_spec(name: str) -> ScaleSpec:
    """The spec of a scale class; UnknownScaleClass (exit code 2) for a name that is not one."""
    try:
        return SCALE_CLASSES[name]
    except KeyError:
        raise UnknownScaleClass(f"unknown scale class {name!r} (known: {', '.join(SCALE_CLASSES)})") from None


# Block products by (spec, substep), then by (inputs, update-period ends): shared by every scale of a class.
_BLOCKS: dict[tuple[ScaleSpec, float], dict[tuple[int, tuple[int, ...]], np.ndarray]] = {}


@functools.cache
def _linear_chain(spec: ScaleSpec, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of platform + lags, discretized with a zero-order hold at `dt`."""
    wn = 2.0 * math.pi * spec.natural_hz
    p = 2 + len(spec.filter_tau_s)
    a = np.zeros((p, p))
    b = np.zeros(p)
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], b[1] = -wn * wn, -2.0 * spec.damping * wn, wn * wn
    for i, tau in enumerate(spec.filter_tau_s, start=2):
        a[i, i - 1 if i > 2 else 0], a[i, i] = 1.0 / tau, -1.0 / tau
    c = np.zeros(p)
    c[-1 if spec.filter_tau_s else 0] = spec.gain
    m = np.zeros((p + 1, p + 1))
    m[:p, :p], m[:p, p] = a * dt, b * dt
    e = _expm(m)
    return e[:p, :p], e[:p, p], c


def _expm(m: np.ndarray) -> np.ndarray:
    """exp(m) of a small matrix by scaling and squaring a Taylor series, in numpy.

    scipy.linalg.expm would do, but importing scipy.linalg costs ~0.2 s, more than a simulated
    pour; the chain's matrices are at most 6 x 6. Scaled to norm <= 1/2, 20 Taylor terms are past
    float64 precision (0.5^20 / 20! ~ 4e-25), and the squarings keep it to ~1e-14 for these matrices.
    """
    norm = float(np.abs(m).sum(axis=0).max())  # the 1-norm
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    a = m / 2.0**squarings
    term = np.eye(len(m))
    e = term.copy()
    for k in range(1, 21):
        term = term @ a / k
        e += term
    for _ in range(squarings):
        e = e @ e
    return e


class SimScale:
    """Turns the true load (one value per physics substep) into raw readings stamped on arrival.

    `sample(load, now)` feeds the loads of the substeps since the last call and returns every
    output that has reached the host by `now`: (arrival times, raw grams, stability flags or None).
    Readings do not depend on how the calls chunk the loads.

    Speed: one cached block product per call carries the linear chain over all the new substeps
    (and, for the slow classes, sums it over each update period); noise, drift and arrival times
    depend on the output's number only, so they are drawn in blocks of `_BLOCK` outputs ahead.
    """

    def __init__(self, spec: ScaleSpec, rng: np.random.Generator, load_g: float, dt_s: float = 0.001) -> None:
        self.spec = spec
        self.dt = dt_s
        self._rng, phase_rng = rng.spawn(2)
        self._drift_rate = spec.drift_g_s * float(rng.uniform(-1.0, 1.0))
        link = spec.link
        self._timer_phase = float(phase_rng.uniform(0.0, link.latency_timer_s or 1.0))
        self._frame_phase = float(phase_rng.uniform(0.0, link.usb_frame_s or 1.0))
        self._a, self._b, self._c = _linear_chain(spec, dt_s)
        self._p = p = len(self._b)
        self._per_substep = spec.rate_hz * dt_s >= 1.0 - 1e-9
        self.period_s = dt_s if self._per_substep else 1.0 / spec.rate_hz
        self._inv_res = 1.0 / spec.resolution_g
        self._resolution = np.array(spec.resolution_g)  # 0-d: a Python float costs the ufunc ~1 us to convert
        self._flags = spec.stability_band_g is not None
        self._k_scale = spec.nonlinearity / spec.full_scale_g
        self._k_res = self._k_scale * spec.resolution_g  # the nonlinearity for values in resolution steps
        # [state; running sum of the update period (slow classes); inputs] of one block product; the
        # per-substep classes' product has a constant 1 between the state and the inputs (`_fast_block`)
        self._state_len = p if self._per_substep else p + 1
        self._z = np.zeros(self._state_len + 1 + _MAX_CHUNK)
        self._z[0] = load_g  # at rest under the initial load
        self._z[2:p] = load_g
        if self._per_substep:
            self._z[p] = 1.0
        self._blocks = _BLOCKS.setdefault((spec, dt_s), {})  # shared by every scale of the class
        self._n_in = 0  # substeps fed so far
        self._n_out = 0  # outputs made so far
        self._n_sent = 0  # outputs handed to the host so far
        self._base = 0  # output number of column 0 of `_buf`
        self._buf = np.zeros((4, 0))  # per output: to add, arrival time, value, stable (see _extend)
        self._walk = 0.0
        self._held = 0  # loads held in `_z` until their update period ends (slow classes)
        self._last_cut = 0  # substep that ended the last update period
        self._next_cut = self._period_end(1)
        self._sum_total, self._n_total = 0.0, 0  # over `_updates`
        self._updates: deque[tuple[float, int]] = deque(maxlen=spec.average_updates)
        self._recent: deque[float] = deque(maxlen=max(1, round(spec.stability_window_s * spec.rate_hz)))
        self._feed = self._feed_fast if self._per_substep else self._feed_slow
        self._extend(_BLOCK if self._per_substep else _BLOCK // 16)

    # -- precomputed per output: what does not depend on the load --------------------------

    def _extend(self, n: int) -> None:
        """Make room for `n` more outputs: drop the delivered ones, draw the next ones.

        Rows of `_buf`: drift + walk + noise (in resolution steps), arrival time, value, stable (1.0).
        """
        spec, link = self.spec, self.spec.link
        keep = self._n_sent - self._base
        first = self._base + self._buf.shape[1] + 1  # 1-based number of the first new output
        t = np.arange(first, first + n) * self.period_s
        draws = self._rng.standard_normal((2, n))
        walk = np.cumsum(draws[0])
        walk *= spec.drift_walk_g_sqrt_s * math.sqrt(self.period_s)
        walk += self._walk
        self._walk = float(walk[-1])
        new = np.zeros((4, n))
        np.multiply(t, self._drift_rate, out=new[0])
        new[0] += walk
        draws[1] *= spec.noise_g
        new[0] += draws[1]
        new[0] *= self._inv_res
        arrive = new[1]
        np.add(t, link.fixed_s + link.wire_s, out=arrive)
        for period, phase in ((link.latency_timer_s, self._timer_phase), (link.usb_frame_s, self._frame_phase)):
            if period > 0:  # wait for the next tick of the adapter's timer, then of the USB frame
                arrive -= phase
                arrive /= period
                np.ceil(arrive, out=arrive)
                arrive *= period
                arrive += phase
        self._buf = np.concatenate([self._buf[:, keep:], new], axis=1)
        self._add, self._stamps, self._values = self._buf[0], self._buf[1], self._buf[2]
        self._stamp_list = self._stamps.tolist()  # bisect on a list beats a numpy call per read
        self._width = self._buf.shape[1]
        self._base = self._n_sent
        if not self._per_substep:
            self._add_list = self._buf[0].tolist()  # the slow classes work in plain floats

    def _block(self, n: int, cuts: tuple[int, ...] = ()) -> np.ndarray:
        """M with M @ [state; n inputs] = [outputs; next state].

        Per-substep classes: the n outputs (in resolution steps). Slow classes: the filtered
        signal summed over each update period ending inside the chunk (after substep `cuts[i]`),
        then the state with the running sum of the period still open.
        """
        key = (n, cuts)
        m = self._blocks.get(key)
        if m is not None:
            return m
        a, b, c, p = self._a, self._b, self._c, self._p
        q = self._state_len
        s = np.zeros((p, q + n))
        s[:, :p] = np.eye(p)
        acc = np.zeros(q + n)
        if q > p:
            acc[p] = 1.0  # the running sum carries over
        rows = []
        for j in range(n):
            s = a @ s
            s[:, q + j] += b
            y = c @ s
            if self._per_substep:
                rows.append(y * self._inv_res)
                continue
            acc += y
            if j + 1 in cuts:
                rows.append(acc)
                acc = np.zeros(q + n)
        m = np.vstack([*rows, s] if self._per_substep else [*rows, s, acc])
        if len(self._blocks) > 4096:  # irregular reads: keep the cache bounded
            self._blocks.clear()
        self._blocks[key] = m
        return m

    def _fast_block(self, n: int) -> np.ndarray:
        """`_block(n)` of a per-substep class with the rows of 1 + k y added after the outputs y.

        It takes [state; 1; n inputs]: the product then hands over both factors of the quadratic
        nonlinearity, y (1 + k y), so the elementwise work after it is four numpy calls, not six.
        """
        m, p = self._block(n), self._p
        y_state, y_in = m[:n, :p], m[:n, p:]
        ext = np.zeros((2 * n + p, p + 1 + n))
        ext[:n, :p], ext[:n, p + 1:] = y_state, y_in
        ext[n:2 * n, :p], ext[n:2 * n, p + 1:] = self._k_res * y_state, self._k_res * y_in
        ext[n:2 * n, p] = 1.0
        ext[2 * n:, :p], ext[2 * n:, p + 1:] = m[n:, :p], m[n:, p:]
        self._blocks[n] = ext  # (keyed by the bare count: `_block`'s keys are tuples)
        return ext

    # -- feeding and reading ------------------------------------------------------------

    def sample(self, load_g: Sequence[float] | np.ndarray,
               now_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Feed the loads of the next substeps; return (stamps, raw grams, stable flags) arrived by `now_s`.

        The returned arrays are views that stay valid (they are never written again).
        """
        n = len(load_g)
        if n <= _MAX_CHUNK:
            self._feed(load_g, n)
        else:
            for start in range(0, n, _MAX_CHUNK):
                chunk = load_g[start:start + _MAX_CHUNK]
                self._feed(chunk, len(chunk))
        base = self._base
        lo = self._n_sent - base
        hi = min(bisect_right(self._stamp_list, now_s, lo), self._n_out - base)
        self._n_sent = hi + base
        stable = self._buf[3, lo:hi] > 0.5 if self._flags else None
        return self._stamps[lo:hi], self._values[lo:hi], stable

    def _feed_fast(self, load: np.ndarray, n: int) -> None:
        """One output per substep: one block product, then elementwise work in place."""
        i = self._n_out - self._base
        if i + n > self._width:
            self._extend(_BLOCK)
            i = self._n_out - self._base
        p, z = self._p, self._z
        z[p + 1:p + 1 + n] = load
        m = self._blocks.get(n)
        out = (self._fast_block(n) if m is None else m).dot(z[:p + 1 + n])  # in resolution steps
        z[:p] = out[2 * n:]
        dest = self._values[i:i + n]
        # y (1 + k y) (the quadratic nonlinearity) + drift and noise, rounded to whole resolution steps
        np.multiply(out[:n], out[n:2 * n], out=dest)
        np.add(dest, self._add[i:i + n], out=dest)
        np.rint(dest, out=dest)
        np.multiply(dest, self._resolution, out=dest)
        self._n_in += n
        self._n_out += n

    def _feed_slow(self, load: np.ndarray, n: int) -> None:
        """Hold the loads; carry the chain over them once an output is due (or the buffer is full)."""
        q, z = self._state_len, self._z
        start = 0
        while start < n:
            take = min(n - start, _MAX_CHUNK - self._held)
            at = q + self._held
            z[at:at + take] = load[start:start + take]
            self._held += take
            self._n_in += take
            start += take
            if self._held == _MAX_CHUNK:
                self._carry()
        if self._next_cut <= self._n_in:
            self._carry()

    def _carry(self) -> None:
        """One block product over the held loads, with an output for each update period they end."""
        q, z, held = self._state_len, self._z, self._held
        first = self._n_in - held  # substeps fed before the held ones
        ends = []
        while self._next_cut <= self._n_in:
            ends.append(self._next_cut)
            self._next_cut = self._period_end(self._n_out + len(ends) + 1)
        out = self._block(held, tuple(e - first for e in ends)) @ z[:q + held]
        self._held = 0
        z[:q] = out[len(ends):]
        for total, end in zip(out[:len(ends)].tolist(), ends, strict=True):
            self._output(total, end - self._last_cut)
            self._last_cut = end

    def _period_end(self, k: int) -> int:
        """The substep that ends update period k (1-based)."""
        return int(math.floor(k * self.period_s / self.dt + 1e-9))

    def _output(self, period_sum: float, period_n: int) -> None:
        """One output of a slow class: mean over the last updates, nonlinearity, noise, quantization."""
        spec = self.spec
        updates = self._updates
        if len(updates) == updates.maxlen:
            old_sum, old_n = updates[0]
            self._sum_total -= old_sum
            self._n_total -= old_n
        updates.append((period_sum, period_n))
        self._sum_total += period_sum
        self._n_total += period_n
        x = self._sum_total / self._n_total
        if self._n_out + 1 > self._base + self._width:
            self._extend(_BLOCK // 16)
        i = self._n_out - self._base
        buf = self._buf
        y = round(x * (1.0 + self._k_scale * x) * self._inv_res + self._add_list[i]) * spec.resolution_g
        buf[2, i] = y
        if spec.stability_band_g is not None:
            self._recent.append(y)  # the scale stood still before the first output
            buf[3, i] = max(self._recent) - min(self._recent) <= spec.stability_band_g + 1e-9
        self._n_out += 1


@dataclass(frozen=True)
class StepResponse:
    """How a class answers a load step, by the samples' arrival stamps (the host's view)."""

    dead_time_s: float  # step to the first sample that moved by 2% of it
    rise_s: float  # 10% to 90% of the step
    settle_s: float  # step to the last sample outside +-1% of the step
    rate_hz: float  # samples reaching the host per second


def step_response(spec: ScaleSpec, step_g: float = 100.0, at_s: float = 1.0, dt_s: float = 0.001) -> StepResponse:
    """Measure a class's step response: a noise-free, linear copy of it under a load step at `at_s`."""
    quiet = replace(spec, noise_g=0.0, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0, nonlinearity=0.0, gain=1.0,
                    resolution_g=1e-6)
    base = 200.0
    scale = SimScale(quiet, np.random.default_rng(0), base, dt_s)
    n = int(round((at_s + 3.0) / dt_s))
    load = np.where(np.arange(1, n + 1) * dt_s > at_s + 1e-12, base + step_g, base)
    t, g, _ = scale.sample(load, n * dt_s)
    frac = (g - base) / step_g
    after = t > at_s

    def first(level: float) -> float:
        hit = np.flatnonzero(after & (frac >= level))
        return float(t[hit[0]]) - at_s if len(hit) else math.nan

    outside = np.flatnonzero(after & (np.abs(frac - 1.0) > 0.01))
    settle = float(t[outside[-1] + 1]) - at_s if len(outside) and outside[-1] + 1 < len(t) else 0.0
    return StepResponse(first(0.02), first(0.9) - first(0.1), settle, (len(t) - 1) / float(t[-1] - t[0]))
