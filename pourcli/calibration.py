"""Scale calibration: tare, known masses, a fitted response, drift and noise over time.

The fit is tare-relative, because every pour is: grams = c1 (r - r0) + c2 (r - r0)^2, with r0 the
empty-scale reading and one point per known mass (least squares, no intercept). `linear` fits c1,
`quadratic` also c2 (it takes out the load cells' ~1% nonlinearity). The result is stored as a
plain polynomial in the raw reading (`ScaleCalibration`, rig/config.py) and applied by the rig to
every raw sample from then on. Residuals are always `calibrated(r_i) - calibrated(r0) - m_i`, the
error a pour of m_i grams would carry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pourcli.errors import BadInput
from pourcli.rig.base import Clock, Rig
from pourcli.rig.config import (
    PLAUSIBLE,
    ScaleCalibration,
    load_rig_config,
    plausible_coefficients,
    save_calibration,
)
from pourcli.sessions import now_iso

LBF_G = 453.59237  # the paper's 1.0 lbf test weight, in grams
MODELS = ("auto", "linear", "quadratic")
POLL_S = 0.05  # how often a measurement reads new samples
MAX_KNOWN_MASS_G = 50_000.0  # a lab's bench scales weigh up to tens of kg; more is a typo (or kg as g)
MAX_DRIFT_S = 3600.0  # a drift test of an hour at most (its samples are held in memory: ~100 MB at 1 kHz)


class CalibrationError(BadInput):
    """A calibration that cannot be done or trusted as asked: nothing is stored (exit code 2)."""


class ScaleSource(Protocol):
    """Raw scale samples (no calibration applied) and the clock they are stamped on."""

    clock: Clock

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps, raw values) of every sample since the last call."""
        ...


class RigScale:
    """The scale of a connected rig built without a calibration (e.g. `SimRig(calibration=None)`)."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.clock = rig.clock

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        reading = self.rig.read()
        return reading.weight_t_s, reading.weight_g


@dataclass(frozen=True)
class Measurement:
    """A settled reading: the mean over the last window and how much the samples scatter."""

    mean: float
    std: float  # of the raw samples in the window
    n: int  # samples in the window
    waited_s: float  # from the start of the measurement until it settled

    @property
    def standard_error(self) -> float:
        return self.std / math.sqrt(max(self.n, 1))


@dataclass(frozen=True)
class SettleRule:
    """When a reading counts as settled: the means of four quarters of the window agree."""

    window_s: float = 1.0
    tolerance_g: float = 0.3  # peak-to-peak of the quarter means
    min_wait_s: float = 0.5  # the platform rings and the load cell creeps right after placing
    timeout_s: float = 15.0


def measure(source: ScaleSource, rule: SettleRule = SettleRule(), what: str = "the reading") -> Measurement:
    """Wait until the reading settles; raise CalibrationError when it never does."""
    clock = source.clock
    start = clock.now()
    source.samples()  # drop whatever arrived before the load was in place
    ts: list[np.ndarray] = []
    gs: list[np.ndarray] = []
    spread = math.nan
    while True:
        clock.sleep_until(clock.now() + POLL_S)
        t, g = source.samples()
        ts.append(np.asarray(t, dtype=float))
        gs.append(np.asarray(g, dtype=float))
        now = clock.now()
        if now - start >= max(rule.min_wait_s, rule.window_s):
            t_all, g_all = np.concatenate(ts), np.concatenate(gs)
            in_window = t_all >= now - rule.window_s
            window_t, window_g = t_all[in_window], g_all[in_window]
            quarters = [q for q in np.array_split(window_g, 4) if len(q)]
            if len(quarters) == 4:
                means = [float(q.mean()) for q in quarters]
                spread = max(means) - min(means)
                if spread <= rule.tolerance_g:
                    return Measurement(float(window_g.mean()), float(window_g.std()), len(window_g), now - start)
            if len(window_t) == 0 and now - start > rule.min_wait_s + 1.0:
                raise CalibrationError(f"the scale sends no samples while measuring {what}")
        if now - start >= rule.timeout_s:
            raise CalibrationError(
                f"{what} never settled within {rule.timeout_s:g} s (it still moved {spread:.2f} g within "
                f"{rule.window_s:g} s, tolerance {rule.tolerance_g:g} g): keep the scale still, or raise --tolerance"
            )


# -- fitting -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Point:
    mass_g: float  # the known mass (0 for the tare)
    raw: Measurement


@dataclass(frozen=True)
class Fit:
    model: str  # "linear" | "quadratic" | "current" (the calibration in use before)
    calibration: ScaleCalibration
    residuals_g: tuple[float, ...]  # one per known mass
    exact: bool  # as many masses as free coefficients: residuals are zero by construction

    @property
    def rms_g(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.residuals_g))))

    @property
    def max_abs_g(self) -> float:
        return float(np.max(np.abs(self.residuals_g)))


@dataclass(frozen=True)
class CalibrationReport:
    tare: Point
    points: tuple[Point, ...]
    before: Fit
    linear: Fit
    quadratic: Fit | None
    chosen: Fit
    noise_g: float  # the standard error of one settled reading (largest over the points)
    reason: str  # why `chosen` was chosen

    @property
    def improvement_g(self) -> float:
        return self.before.rms_g - self.chosen.rms_g

    @property
    def floor_g(self) -> float:
        """The least improvement that is not noise: a difference of two readings, three standard errors."""
        return 3.0 * self.noise_g * math.sqrt(2.0)

    @property
    def improves(self) -> bool:
        """Whether the new fit is better than the calibration in use by more than the noise (else keep that)."""
        return self.improvement_g > self.floor_g

    def kept_note(self, in_use: str) -> str:
        return (f"{in_use} is kept: the {self.chosen.model} fit is no better (rms {self.chosen.rms_g:.3f} g against "
                f"{self.before.rms_g:.3f} g; noise floor {self.floor_g:.3f} g); nothing stored")


def check_masses(masses: Sequence[float]) -> tuple[float, ...]:
    """The known masses as given, validated (bad input raises CalibrationError)."""
    if not masses:
        raise CalibrationError("give at least one known mass (--mass GRAMS, repeatable)")
    for m in masses:
        if not math.isfinite(m) or m <= 0:
            raise CalibrationError(f"a known mass must be a positive number of grams, got {m:g}")
        if m > MAX_KNOWN_MASS_G:
            raise CalibrationError(f"a known mass of {m:g} g is beyond any scale under a receiving container "
                                   f"(at most {MAX_KNOWN_MASS_G:g} g); give the masses in grams")
    if len(set(masses)) != len(masses):
        raise CalibrationError("the known masses must be different from each other")
    return tuple(float(m) for m in masses)


def residuals(calibration: ScaleCalibration, tare: Point, points: Sequence[Point]) -> tuple[float, ...]:
    zero = float(calibration.apply(tare.raw.mean))
    return tuple(float(calibration.apply(p.raw.mean)) - zero - p.mass_g for p in points)


def fit_polynomial(tare: Point, points: Sequence[Point], degree: int) -> ScaleCalibration:
    """grams = sum_k c_k (r - r0)^k, k = 1..degree, least squares; returned as a polynomial in r."""
    r0 = tare.raw.mean
    d = np.array([p.raw.mean - r0 for p in points])
    m = np.array([p.mass_g for p in points])
    design = np.column_stack([d**k for k in range(1, degree + 1)])
    c, *_ = np.linalg.lstsq(design, m, rcond=None)
    # Expand sum_k c_k (r - r0)^k into powers of r.
    poly = np.polynomial.Polynomial([0.0])
    shift = np.polynomial.Polynomial([-r0, 1.0])
    for k, ck in enumerate(c, start=1):
        poly = poly + ck * shift**k
    coeffs = tuple(float(x) for x in poly.coef) + (0.0,) * (degree + 1 - len(poly.coef))
    return ScaleCalibration(coefficients=coeffs, fitted_at=now_iso())


def _fit(model: str, tare: Point, points: Sequence[Point], degree: int) -> Fit:
    cal = fit_polynomial(tare, points, degree)
    return Fit(model, cal, residuals(cal, tare, points), exact=len(points) <= degree)


def fit_response(
    tare: Point, points: Sequence[Point], current: ScaleCalibration, model: str = "auto"
) -> CalibrationReport:
    """Fit the scale's response and choose the model; raise CalibrationError if it cannot be trusted."""
    if model not in MODELS:
        raise CalibrationError(f"unknown model {model!r} (one of {', '.join(MODELS)})")
    ordered = sorted(points, key=lambda p: p.mass_g)
    previous = tare
    for p in ordered:
        if p.raw.mean <= previous.raw.mean:
            raise CalibrationError(
                f"the reading with {p.mass_g:g} g ({p.raw.mean:.2f}) is not above the one with "
                f"{previous.mass_g:g} g ({previous.raw.mean:.2f}): was the mass on the scale?"
            )
        previous = p
    if model == "quadratic" and len(points) < 2:
        raise CalibrationError("a quadratic fit needs at least two known masses")
    noise = max(p.raw.standard_error for p in (tare, *points))
    before = Fit("current", current, residuals(current, tare, points), exact=False)
    linear = _fit("linear", tare, points, 1)
    quadratic = _fit("quadratic", tare, points, 2) if len(points) >= 2 else None
    chosen, reason = _choose(model, linear, quadratic, noise)
    report = CalibrationReport(tare, tuple(points), before, linear, quadratic, chosen, noise, reason)
    _check_monotone(chosen.calibration, tare, ordered[-1])
    if not plausible_coefficients(chosen.calibration.coefficients):
        raise CalibrationError(f"the {chosen.model} fit {list(chosen.calibration.coefficients)} is no scale's "
                               f"({PLAUSIBLE}): check the masses and the scale's units; nothing stored")
    return report


def _choose(model: str, linear: Fit, quadratic: Fit | None, noise: float) -> tuple[Fit, str]:
    if model == "linear":
        return linear, "asked for"
    if model == "quadratic":
        return quadratic, "asked for"
    if quadratic is None:
        return linear, "one known mass: only a linear fit is possible"
    significant = 3.0 * noise
    if linear.max_abs_g > significant and quadratic.rms_g < linear.rms_g:
        return quadratic, f"the linear fit leaves {linear.max_abs_g:.2f} g, above 3x the noise ({significant:.3f} g)"
    return linear, f"the linear fit is within 3x the noise ({significant:.3f} g)"


def _check_monotone(cal: ScaleCalibration, tare: Point, heaviest: Point) -> None:
    """A calibration must read more for more load over (and a bit beyond) the calibrated range."""
    r0, r1 = tare.raw.mean, heaviest.raw.mean
    grid = np.linspace(r0, r0 + 1.5 * (r1 - r0), 200)
    if np.any(np.diff(cal.apply(grid)) <= 0):
        raise CalibrationError("the fit is not increasing over the calibrated range: check the masses; nothing stored")


# -- the procedure -----------------------------------------------------------------------------


def calibrate(
    source: ScaleSource,
    masses: Sequence[float],
    place: Callable[[float], None],
    *,
    current: ScaleCalibration | None = None,
    model: str = "auto",
    rule: SettleRule = SettleRule(),
    on_point: Callable[[Point], None] | None = None,
) -> CalibrationReport:
    """Tare, then each known mass in turn: `place(mass_g)` puts it on the scale (0 = empty)."""
    masses = check_masses(masses)
    place(0.0)
    tare = Point(0.0, measure(source, rule, "the empty scale"))
    if on_point:
        on_point(tare)
    points = []
    for m in masses:
        place(m)
        p = Point(m, measure(source, rule, f"the reading with {m:g} g"))
        points.append(p)
        if on_point:
            on_point(p)
    place(0.0)
    return fit_response(tare, points, current or ScaleCalibration(), model)


def store(report: CalibrationReport, rig_kind: str, config_path: str | None = None, scale_class: str = "") -> str:
    """Save the chosen fit with the rig configuration; returns the file it was written to.

    On the simulated rig the fit is stored with the `scale_class` it was made on, and applied only to it.
    """
    fit = report.chosen
    note = (f"{fit.model} fit, masses {', '.join(f'{p.mass_g:g}' for p in report.points)} g, "
            f"rms {fit.rms_g:.3f} g (was {report.before.rms_g:.3f} g)")
    cal = ScaleCalibration(fit.calibration.coefficients, fit.calibration.fitted_at, note,
                           scale_class if rig_kind == "sim" else "")
    return str(save_calibration(rig_kind, cal, config_path))


def load_calibration(rig_kind: str, config_path: str | None = None,
                     scale_class: str | None = None) -> ScaleCalibration | None:
    """The stored raw -> grams fit of a rig kind (called, it is its `apply`), or None (identity) when
    none is stored (on the simulated rig: none for the scale class `scale_class`, None = `[sim] scale`)."""
    return load_rig_config(config_path).stored_calibration(rig_kind, scale_class)


# -- drift -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DriftReport:
    mass_g: float
    duration_s: float
    n: int
    mean_g: float  # the whole load on the scale (with the receiving container on it, if any)
    drift_g: float  # mean of the last 10% minus the mean of the first 10% of the record
    slope_g_per_min: float  # least-squares trend
    peak_to_peak_g: float  # of 1 s means: what a pour could see as a wrong amount
    noise_g: float  # std of the raw samples about their 1 s means
    t_s: np.ndarray  # 1 s means, for plotting
    means_g: np.ndarray


def record_drift(
    source: ScaleSource,
    mass_g: float,
    seconds: float,
    place: Callable[[float], None],
    *,
    apply: Callable[[np.ndarray], np.ndarray] | None = None,
    rule: SettleRule = SettleRule(),
    on_progress: Callable[[float], None] | None = None,
) -> DriftReport:
    """Hold `mass_g` on the scale for `seconds` (after it settled) and measure drift and noise."""
    if not math.isfinite(mass_g) or mass_g <= 0:
        raise CalibrationError(f"the drift test mass must be a positive number of grams, got {mass_g:g}")
    if not math.isfinite(seconds) or seconds < 10:
        raise CalibrationError(f"--drift needs at least 10 seconds, got {seconds:g}")
    place(mass_g)
    measure(source, rule, f"the reading with {mass_g:g} g")
    clock = source.clock
    start = clock.now()
    ts, gs = [], []
    while clock.now() - start < seconds:
        clock.sleep_until(min(start + seconds, clock.now() + 0.25))
        t, g = source.samples()
        ts.append(np.asarray(t, dtype=float))
        gs.append(np.asarray(g, dtype=float))
        if on_progress:
            on_progress(clock.now() - start)
    place(0.0)
    t = np.concatenate(ts) - start
    g = np.concatenate(gs)
    inside = t < seconds  # whole seconds only: the last 1 s mean is not a single sample
    t, g = t[inside], g[inside]
    if len(g) < 20:
        raise CalibrationError(f"the scale sent only {len(g)} samples in {seconds:g} s")
    if apply is not None:
        g = np.asarray(apply(g), dtype=float)
    return summarize_drift(mass_g, t, g)


def summarize_drift(mass_g: float, t: np.ndarray, g: np.ndarray) -> DriftReport:
    seconds = np.floor(t).astype(int)
    keys = np.unique(seconds)
    means = np.array([g[seconds == k].mean() for k in keys])
    per_sample_mean = means[np.searchsorted(keys, seconds)]
    tenth = max(1, len(means) // 10)
    slope = float(np.polyfit(keys.astype(float), means, 1)[0]) * 60.0 if len(means) >= 2 else 0.0
    return DriftReport(
        mass_g=mass_g,
        duration_s=float(t[-1] - t[0]),
        n=len(g),
        mean_g=float(g.mean()),
        drift_g=float(means[-tenth:].mean() - means[:tenth].mean()),
        slope_g_per_min=slope,
        peak_to_peak_g=float(means.max() - means.min()),
        noise_g=float(np.std(g - per_sample_mean)),
        t_s=keys.astype(float) + 0.5,
        means_g=means,
    )
