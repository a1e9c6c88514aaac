"""Identify a twin's parameters from recorded pours (scipy.optimize), and judge it on held-out pours.

Three steps, each on what determines it best:
1. The scale's class, rate and noise straight from the data: the class the trials name (or their
   wire protocol implies, or the nearest by rate), the readings per second, and the spread of the
   readings while nothing moves (the tare window).
2. The motor's lag from the commands: a simulated motor driven by the recorded `omega_cmd` must
   reproduce the recorded encoder angle (a bounded scalar minimization).
3. The lip, the capillary hold-back, the drop height and the sloshing surface's frequency and
   damping (which need a physics run through the recorded angles) in an outer Nelder-Mead, and for
   each of its points the scale's platform, low-pass, delay and nonlinearity (which only re-filter
   the tapped load) in an inner one. The objective, per trial, is the mean squared weight-trace
   error plus the squared final-amount error.
Some trials are held out of the fit; for them the report compares the default simulator and the
twin side by side.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import OptimizeResult, minimize, minimize_scalar

from pourcli.containers import Container, Material
from pourcli.errors import BadInput, OperationFailed
from pourcli.rig.sim.motor import SimMotor
from pourcli.rig.sim.rig import SimRigConfig
from pourcli.rig.sim.scale import SCALE_CLASSES
from pourcli.sessions import Trial
from pourcli.twin.params import TwinParams
from pourcli.twin.replay import LoadTrace, Prediction, Recording, predict, replay_load

MIN_RAW_SAMPLES = 20
MIN_POURED_G = 2.0  # a trial that poured less shows nothing of the flow
HELD_OUT_EVERY = 3  # every third trial (at least one) is held out
# Search box of each fitted parameter (lower, upper).
PHYSICS_BOUNDS = {
    "lip_cd": (0.3, 1.0),
    "capillary_mm": (0.5, 6.0),
    "drop_mm": (20.0, 400.0),
    "surface_frequency_factor": (0.5, 2.0),
    "surface_damping_factor": (0.2, 5.0),
}
SCALE_BOUNDS = {
    "scale_natural_hz": (0.5, 40.0),
    "scale_damping": (0.1, 2.0),
    "scale_filter_tau_s": (0.0005, 0.3),
    "scale_delay_s": (0.0, 0.5),
    "scale_nonlinearity": (-0.05, 0.05),
}
# What a hardware trial's `scale` attribute (its wire protocol) says about the class of scale it is.
PROTOCOL_CLASSES = {"mt-sics": ("lab-balance",), "stream": ("load-cell", "load-cell-80")}
LAG_BOUNDS_S = (0.002, 0.5)
# A twin whose training traces miss the recordings by more than this fraction of the poured amount
# (or than 2 g) has not found the rig: the simulator's structure cannot reproduce these pours.
MAX_RELATIVE_RMS = 0.15


class TwinError(BadInput):
    """Trials that cannot make a twin, or whose best fit still misses them (exit code 2)."""


class TwinFitFailed(OperationFailed):
    """The fit did not converge within its budget of physics runs (exit code 1)."""


@dataclass(frozen=True)
class FitProgress:
    stage: str
    evaluations: int
    best: float  # objective so far (g^2)


@dataclass(frozen=True)
class HeldOut:
    name: str
    recorded_g: float
    default: Prediction
    twin: Prediction


@dataclass(frozen=True)
class FitResult:
    params: TwinParams
    defaults: TwinParams
    train: list[Recording]
    held_out: list[Recording]
    comparison: list[HeldOut]
    train_rms_g: float
    motor_lag_rms_deg: float | None  # None: no trial carried motor commands (the default lag is kept)
    evaluations: int


def recording_of(trial: Trial, name: str, container: Container, material: Material) -> Recording:
    """The fit's view of a trial; TwinError says why a trial cannot be used."""
    if trial.container != container.id:
        raise TwinError(f"{name}: a trial of the {trial.container}, not the {container.id}")
    if trial.material != material.id:
        raise TwinError(f"{name}: a trial of {trial.material}, not {material.id}")
    if material.is_granular:
        raise TwinError(f"{name}: twins are fitted on liquids only ({material.id} is granular)")
    t, g = np.asarray(trial.weight_raw_t_s, float), np.asarray(trial.weight_raw_g, float)
    tare = trial.tare_g
    usable = (
        len(t) >= MIN_RAW_SAMPLES and len(t) == len(g) and np.all(np.isfinite(t)) and np.all(np.isfinite(g))
        and np.all(np.diff(t) >= 0) and (t < 0).any() and trial.n_ticks > 1 and math.isfinite(tare)
        and math.isfinite(trial.poured_g)
    )
    if not usable:
        raise TwinError(f"{name}: no usable raw weight data (weight_raw_g / weight_raw_t_s with the tare window)")
    if trial.poured_g < MIN_POURED_G:
        raise TwinError(f"{name}: poured only {trial.poured_g:.1f} g, too little to show the flow")
    return Recording(name, container, material, trial.initial_g, float(tare), np.asarray(trial.t_s, float),
                     np.asarray(trial.angle_deg, float), np.asarray(trial.omega_cmd_deg_s, float), t, g,
                     float(trial.poured_g), str(trial.extra.get("scale", "")))


def split(recordings: Sequence[Recording]) -> tuple[list[Recording], list[Recording]]:
    """(train, held out): every third trial, starting with the second, is held out."""
    if len(recordings) < 2:
        raise TwinError("a twin needs at least 2 usable trials (some are held out to check it)")
    held = [r for i, r in enumerate(recordings) if i % HELD_OUT_EVERY == 1]
    return [r for i, r in enumerate(recordings) if i % HELD_OUT_EVERY != 1], held


def scale_rate_hz(recordings: Sequence[Recording]) -> float:
    """Readings per second (by count: arrival stamps bunch on a USB adapter's latency timer)."""
    return float(np.median([(len(r.raw_t_s) - 1) / (r.raw_t_s[-1] - r.raw_t_s[0]) for r in recordings]))


def scale_class_of(recordings: Sequence[Recording], rate_hz: float) -> str:
    """The class of scale the trials were recorded with: named (sim), implied by the protocol, else by the rate."""
    named = {r.scale for r in recordings}
    only = named.pop() if len(named) == 1 else ""
    if only in SCALE_CLASSES:
        return only
    candidates = PROTOCOL_CLASSES.get(only, tuple(SCALE_CLASSES))
    return min(candidates, key=lambda c: abs(math.log(SCALE_CLASSES[c].rate_hz / rate_hz)))


def scale_noise_g(recordings: Sequence[Recording]) -> float:
    """The spread of the still scale: readings in the tare window less their linear trend."""
    spreads = []
    for r in recordings:
        w = r.tare_window
        if w.sum() >= 5:
            t, g = r.raw_t_s[w], r.raw_g[w]
            residual = g - np.polyval(np.polyfit(t, g, 1), t)
            spreads.append(float(np.std(residual, ddof=2)))
    return float(np.median(spreads)) if spreads else SimRigConfig().scale.noise_g


def _motor_angle(rec: Recording, lag_s: float, dt: float = 0.001) -> np.ndarray:
    """The angle at each tick of a simulated motor that received the recorded commands."""
    motor = SimMotor(replace(SimRigConfig().motor, lag_s=lag_s), angle_deg=float(rec.angle_deg[0]))
    out = np.empty(len(rec.tick_t_s))
    out[0] = rec.angle_deg[0]
    for i in range(1, len(rec.tick_t_s)):
        motor.command(float(rec.omega_cmd_deg_s[i - 1]))
        for _ in range(max(1, int(round((rec.tick_t_s[i] - rec.tick_t_s[i - 1]) / dt)))):
            motor.step(dt)
        out[i] = motor.true_angle_deg
    return out


def fit_motor_lag(recordings: Sequence[Recording]) -> tuple[float, float] | None:
    """(lag, angle RMS) from the trials that carry motor commands, or None when none does."""
    driven = [r for r in recordings if np.all(np.isfinite(r.omega_cmd_deg_s)) and np.any(r.omega_cmd_deg_s != 0)]
    if not driven:
        return None

    def cost(lag_s: float) -> float:
        return float(np.mean([np.mean((_motor_angle(r, lag_s) - r.angle_deg) ** 2) for r in driven]))

    res = minimize_scalar(cost, bounds=LAG_BOUNDS_S, method="bounded", options={"xatol": 1e-4})
    return float(res.x), math.sqrt(float(res.fun))


class _Box:
    """Nelder-Mead works in the unit box of the named parameters' bounds."""

    def __init__(self, bounds: dict[str, tuple[float, float]]) -> None:
        self.names = list(bounds)
        self.lo = np.array([b[0] for b in bounds.values()])
        self.hi = np.array([b[1] for b in bounds.values()])

    def unit(self, params: TwinParams) -> np.ndarray:
        x = np.array([getattr(params, n) for n in self.names])
        return np.clip((x - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    def params(self, base: TwinParams, u: np.ndarray) -> TwinParams:
        x = self.lo + np.clip(u, 0.0, 1.0) * (self.hi - self.lo)
        return replace(base, **{n: float(v) for n, v in zip(self.names, x, strict=True)})

    def simplex(self, u0: np.ndarray, step: float) -> np.ndarray:
        pts = [u0]
        for i in range(len(u0)):
            p = u0.copy()
            p[i] = p[i] + step if p[i] + step <= 1.0 else p[i] - step
            pts.append(p)
        return np.array(pts)


def _objective(recs: Sequence[Recording], loads: Sequence[LoadTrace], params: TwinParams) -> float:
    total = 0.0
    for rec, load in zip(recs, loads, strict=True):
        p = predict(rec, load, params)
        total += p.rms_g**2 + p.final_error_g**2
    return total / len(recs)


def fit(
    trials: Sequence[tuple[str, Trial]],
    container: Container,
    material: Material,
    *,
    max_evaluations: int = 400,
    on_progress: Callable[[FitProgress], None] | None = None,
) -> FitResult:
    """Fit a twin to `trials` ((name, trial) pairs). Raises TwinError for bad input or no convergence."""
    recordings = [recording_of(t, name, container, material) for name, t in trials]
    train, held = split(recordings)
    report = on_progress or (lambda p: None)
    defaults = TwinParams.defaults(container, material)
    rate = scale_rate_hz(recordings)
    base = replace(TwinParams.defaults(container, material, scale_class_of(recordings, rate)), scale_rate_hz=rate,
                   scale_noise_g=scale_noise_g(recordings))
    report(FitProgress("motor lag", 0, math.nan))
    lag = fit_motor_lag(train)
    if lag is not None:
        base = replace(base, motor_lag_s=lag[0])

    physics, scale = _Box(PHYSICS_BOUNDS), _Box(SCALE_BOUNDS)
    state = {"evaluations": 0, "best": math.inf, "scale": scale.unit(base)}

    def inner(p: TwinParams) -> tuple[float, TwinParams, OptimizeResult]:
        loads = [replay_load(r, p) for r in train]
        res = minimize(
            lambda u: _objective(train, loads, scale.params(p, u)),
            state["scale"], method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(scale.names),
            options={"initial_simplex": scale.simplex(state["scale"], 0.1), "xatol": 2e-3, "fatol": 1e-3,
                     "maxfev": 200},
        )
        return float(res.fun), scale.params(p, res.x), res

    def outer(u: np.ndarray) -> float:
        value, fitted, res = inner(physics.params(base, u))
        state["evaluations"] += 1
        if value < state["best"]:
            state.update(best=value, scale=res.x, params=fitted)  # the next inner fit starts from here
        report(FitProgress("lip, capillary, drop, surface, scale", state["evaluations"], state["best"]))
        return value

    u0 = physics.unit(base)
    res = minimize(outer, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(physics.names),
                   options={"initial_simplex": physics.simplex(u0, 0.15), "xatol": 5e-3, "fatol": 1e-3,
                            "maxfev": max_evaluations})
    fitted: TwinParams = state.get("params", base)
    if not res.success or not math.isfinite(state["best"]):
        raise TwinFitFailed(f"the fit did not converge within {max_evaluations} evaluations "
                            f"({res.message.strip()}); give it more with --max-evaluations")
    train_rms = math.sqrt(np.mean([predict(r, replay_load(r, fitted), fitted).rms_g ** 2 for r in train]))
    scale_of_pours = float(np.mean([r.poured_g for r in train]))
    if train_rms > max(2.0, MAX_RELATIVE_RMS * scale_of_pours):
        raise TwinError(
            f"the fit did not converge: the best twin still misses the recorded weight by {train_rms:.1f} g RMS "
            f"(pours of {scale_of_pours:.0f} g) — are these trials of this container and liquid?"
        )
    report(FitProgress("held-out check", state["evaluations"], state["best"]))
    comparison = [
        HeldOut(r.name, r.poured_g, predict(r, replay_load(r, defaults), defaults),
                predict(r, replay_load(r, fitted), fitted))
        for r in held
    ]
    return FitResult(fitted, defaults, train, held, comparison, train_rms, lag[1] if lag else None,
                     state["evaluations"])
