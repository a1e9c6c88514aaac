"""Drive the simulated rig through a recorded pour and predict what its scale read.

The recorded encoder angle is imposed on the simulator (the motor is replaced by the trajectory),
so the physics sees exactly the tilt the real container had; the true load on the platform is
tapped at 1 kHz, and the scale model (`scale_reading`) turns it into readings at the recorded
sample times. The physics depends on the lip, capillary and drop parameters only, the reading on
the scale's, so a fit can re-run the cheap scale model many times per physics run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from pourcli.containers import Container, Material
from pourcli.rig.sim.rig import SimRig
from pourcli.task import PourTask
from pourcli.twin.params import TwinParams

SETTLE_WINDOW_S = 0.5  # the pour loop's final-amount window (LoopConfig.settle_window_s)


@dataclass(frozen=True)
class Recording:
    """What a fit uses of one recorded trial (trial time: 0 = the first policy tick)."""

    name: str  # session/file, for reports
    container: Container
    material: Material
    initial_g: float
    tare_g: float
    tick_t_s: np.ndarray
    angle_deg: np.ndarray
    omega_cmd_deg_s: np.ndarray  # NaN where no command was sent (a hand-held demo)
    raw_t_s: np.ndarray
    raw_g: np.ndarray  # untared, as recorded
    poured_g: float
    scale: str = ""  # the trial's `scale` attribute: a scale class (sim) or a wire protocol (hardware)

    @property
    def tare_window(self) -> np.ndarray:
        """The samples the pour loop averaged for the tare (the last 0.5 s before the first tick)."""
        before = self.raw_t_s < 0.0
        if not before.any():
            return before
        return before & (self.raw_t_s >= self.raw_t_s[before][-1] - 0.5)

    @property
    def final_window(self) -> np.ndarray:
        return self.raw_t_s >= self.raw_t_s[-1] - SETTLE_WINDOW_S

    @property
    def tared_g(self) -> np.ndarray:
        return self.raw_g - self.tare_g


class _ImposedAngle:
    """Stands in for the simulated motor: the true angle follows the recorded trajectory."""

    def __init__(self, t_s: np.ndarray, angle_deg: np.ndarray, start_s: float) -> None:
        self._t_s, self._angle = t_s, angle_deg
        self._t = start_s
        self.true_angle_deg = float(np.interp(start_s, t_s, angle_deg))
        self.velocity_deg_s = 0.0
        self.command_deg_s = 0.0

    def command(self, omega_deg_s: float) -> None:
        self.command_deg_s = omega_deg_s

    def advance(self, dt: float, n: int = 1) -> None:
        """`n` steps of `dt` (the rig's motor interface): the angle is where the recording had it."""
        self._t += n * dt
        angle = float(np.interp(self._t, self._t_s, self._angle))
        self.velocity_deg_s = (angle - self.true_angle_deg) / (n * dt)
        self.true_angle_deg = angle

    @property
    def angle_deg(self) -> float:
        return self.true_angle_deg


class _LoadTap:
    """Stands in for the simulated scale: the readings are the true load itself, one per substep."""

    def __init__(self, dt_s: float) -> None:
        self._dt, self._n = dt_s, 0

    def sample(self, load_g: list[float], now_s: float) -> tuple[np.ndarray, np.ndarray, None]:
        t = (self._n + 1 + np.arange(len(load_g))) * self._dt
        self._n += len(load_g)
        return t, np.array(load_g, dtype=float), None


@dataclass(frozen=True)
class LoadTrace:
    """The true load on the platform, one value per physics substep, in trial time."""

    t_s: np.ndarray
    load_g: np.ndarray


def replay_load(rec: Recording, params: TwinParams) -> LoadTrace:
    """Run the physics with `params` through the recorded angle trajectory; return the load."""
    # The recorded container itself (its tilt tables are cached; a copy per lip_cd would rebuild
    # them), with the twin's discharge coefficient set on the liquid below.
    task = PourTask(rec.container, params.material(rec.material), rec.initial_g, math.nan)
    rig = SimRig(task, seed=0, config=params.rig_config(tare_g=rec.tare_g, noise=False))
    rig._source._cd = params.lip_cd  # noqa: SLF001 - what `replace(container, lip_cd=...)` would give
    dt = rig.config.substep_s
    start_s = rec.raw_t_s[0] - 2.0 * dt  # the replay's time zero, in trial time
    t = np.concatenate(([start_s], rec.tick_t_s))
    angle = np.concatenate(([rec.angle_deg[0] if len(rec.angle_deg) else 0.0], rec.angle_deg))
    rig._motor = _ImposedAngle(t, angle, start_s)  # noqa: SLF001 - the replay's whole point
    rig._scale = _LoadTap(dt)  # noqa: SLF001
    with rig:
        rig.clock.sleep_until(rec.raw_t_s[-1] - start_s + 2.0 * dt)
        reading = rig.read()
    return LoadTrace(reading.weight_t_s + start_s, reading.weight_g)


def platform_filter(natural_hz: float, damping: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the scale platform's second-order response, discretized with a zero-order hold.

    The same discretization as `SimScale` (scipy's cont2discrete), in closed form: the fit evaluates
    it thousands of times, where a matrix exponential per call would dominate. Poles p = exp(lambda T);
    the numerator follows from the step response at T and 2T, s(t) = 1 + (l2 e^(l1 t) - l1 e^(l2 t)) / (l1 - l2).
    """
    wn = 2.0 * math.pi * natural_hz
    zeta = damping if abs(damping - 1.0) > 1e-6 else 1.0 + 1e-6  # distinct poles
    root = np.sqrt(complex(zeta * zeta - 1.0))
    l1, l2 = wn * (-zeta + root), wn * (-zeta - root)
    dt = 1.0 / rate_hz

    def step(t: float) -> float:
        return float((1.0 + (l2 * np.exp(l1 * t) - l1 * np.exp(l2 * t)) / (l1 - l2)).real)

    p1, p2 = np.exp(l1 * dt), np.exp(l2 * dt)
    a1, a2 = float(-(p1 + p2).real), float((p1 * p2).real)
    y1, y2 = step(dt), step(2.0 * dt)
    b1 = y1
    b2 = y2 + a1 * y1 - b1
    return np.array([0.0, b1, b2]), np.array([1.0, a1, a2])


def _first_order(dt: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    c = math.exp(-dt / tau)
    return np.array([0.0, 1.0 - c]), np.array([1.0, -c])


def scale_reading(load: LoadTrace, params: TwinParams, at_s: np.ndarray) -> np.ndarray:
    """The noise-free readings of the twin's scale at host times `at_s`, untared.

    `SimScale`'s chain on the tapped load: platform, the low-pass stages, the span, the mean over
    the converter's update periods, the nonlinearity, then the link's mean delay (its wire time,
    half the adapter's latency timer and of a USB frame, the fixed delay). The stages are
    discretized one by one rather than as one system: the difference is a fraction of a substep.
    """
    spec = params.scale_spec(noise=False)
    dt = float(load.t_s[1] - load.t_s[0])
    x0 = float(load.load_g[0])
    b, a = platform_filter(spec.natural_hz, spec.damping, 1.0 / dt)
    x, _ = lfilter(b, a, load.load_g, zi=lfilter_zi(b, a) * x0)
    for tau in spec.filter_tau_s:
        b, a = _first_order(dt, tau)
        x, _ = lfilter(b, a, x, zi=lfilter_zi(b, a) * x0)
    x = x * spec.gain
    link = spec.link
    delay = link.fixed_s + link.wire_s + 0.5 * (link.latency_timer_s + link.usb_frame_s)
    if spec.rate_hz * dt < 1.0 - 1e-9:  # a converter: each output is the mean over its last updates
        window = spec.average_updates / spec.rate_hz
        # Before the trace the platform stood at rest under the first load: x0 per substep back to t0.
        t0 = float(load.t_s[0]) - dt
        area = np.concatenate(([0.0], np.cumsum(x) * dt))
        t_area = np.concatenate(([t0], load.t_s))
        t = at_s - delay

        def integral(u: np.ndarray) -> np.ndarray:
            return np.interp(u, t_area, area) + np.minimum(u - t0, 0.0) * x[0]

        x_at = (integral(t) - integral(t - window)) / window
    else:
        x_at = np.interp(at_s - delay, load.t_s, x)
    return x_at * (1.0 + spec.nonlinearity * x_at / spec.full_scale_g)


@dataclass(frozen=True)
class Prediction:
    """A simulated recording next to the recorded one (grams, tared like the pour loop tares)."""

    tared_g: np.ndarray
    poured_g: float
    rms_g: float  # weight-trace RMS against the recording
    final_error_g: float  # predicted minus recorded final amount


def predict(rec: Recording, load: LoadTrace, params: TwinParams) -> Prediction:
    y = scale_reading(load, params, rec.raw_t_s)
    tared = y - float(np.mean(y[rec.tare_window]))
    poured = float(np.mean(tared[rec.final_window]))
    rms = float(np.sqrt(np.mean((tared - rec.tared_g) ** 2)))
    return Prediction(tared, poured, rms, poured - rec.poured_g)
