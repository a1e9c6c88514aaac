"""The 60 Hz pour loop: tare, pour, return upright, settle — with the safety interlocks.

Each tick: sleep until the tick time on the rig's clock, read the angle and the raw scale
samples, bring them to one tick value (`signal.tick_mean`), filter causally exactly as in
training, step the policy, apply the safety limits and the overshoot guard, command the
velocity. On a rig that knows the truth (the simulated one) the mass really received is
recorded at every tick too. The loop only ends with the container back upright: a fault,
Ctrl-C, SIGTERM, an abort request, an overrun or a timeout all go through `_return_upright`
before the rig is closed. The caller writes the returned `Trial` (its `status` says how the
pour ended).
"""

from __future__ import annotations

import json
import math
import signal as os_signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pourcli import interrupts
from pourcli.policy.base import Observation, Policy
from pourcli.rate import TICK_HZ
from pourcli.rig.base import KnowsTruth, Rig, RigFault
from pourcli.sessions import TIMEOUT_PREFIX, Status, Trial, now_iso
from pourcli.signal import CausalWeightFilter, tick_mean
from pourcli.stall import StallDetector
from pourcli.task import PourTask

MAX_TIMEOUT_S = 600.0  # a pour still going after 10 minutes is no pour: its trial grows with every tick
NOT_UPRIGHT = "the container is NOT back upright"  # in the reason of a pour whose return could not finish


class AbortFlag(Protocol):
    """What a pour watches to stop early: a `threading.Event`, or the dashboard child's request
    (`live.AbortRequest`, which also says why in `reason`)."""

    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class LoopConfig:
    """Limits and timing of one pour. Defaults suit the simulated rig and an MX-64."""

    rate_hz: float = TICK_HZ
    max_angle_deg: float = 150.0  # never tilt further
    min_angle_deg: float = 0.0  # never tilt back past upright (it would pour over the far rim)
    max_speed_deg_s: float = 120.0  # |omega| limit sent to the motor
    timeout_s: float = 30.0  # a pour longer than this is brought back
    started_deg: float = 3.0  # the pour has started once the angle passed this
    upright_deg: float = 1.0  # back upright below this
    return_speed_deg_s: float = 60.0
    return_timeout_s: float = 10.0
    tare_s: float = 0.5  # scale reading averaged before the pour
    settle_min_s: float = 1.0  # always wait this long after upright (stream in flight, platform)
    settle_window_s: float = 0.5
    settle_tolerance_g: float = 0.5  # peak-to-peak of the tick values over the window
    settle_timeout_s: float = 15.0
    # A host stall leaves the motor at its last velocity (and the bus watchdog stops it if the host
    # goes silent), so one late tick is counted, not a fault: the pour faults on what is unsafe, an
    # angle that may have drifted past `max_drift_deg` (|omega| x lateness) or `max_overruns` late
    # ticks in a row.
    overrun_s: float = 0.1  # a tick later than this is late, on a real-time clock
    max_drift_deg: float = 3.0
    max_overruns: int = 3
    # Returning upright is the safe action itself: a late tick never ends it, and a rig call that
    # fails is tried again on the next tick. Only a rig that has not answered for this long is given
    # up (closing it turns the torque off).
    unreachable_s: float = 1.0
    scale_silent_s: float = 1.0  # no scale sample for this long is a fault (a rig's driver may say so sooner)
    # Overshoot guard: once the target is passed, a policy that still tilts forward is overruled
    # and the container brought back; a policy already turning back (omega <= 0) is left alone.
    guard: bool = True
    stall_guard: bool = True  # hover detector: turn back when the pour stalls near the target


@dataclass(frozen=True)
class TickRecord:
    """One tick of a pour, streamed to the dashboard or a progress display."""

    i: int
    t_s: float
    phase: str  # "pour" | "return" | "settle"
    angle_deg: float
    weight_tick_g: float
    weight_g: float
    omega_model_deg_s: float  # NaN when the policy was not stepped
    omega_cmd_deg_s: float
    lateness_s: float  # how late the tick started against its schedule


class PourInterrupted(Exception):
    """Ctrl-C, SIGTERM or an abort request during a pour; `signal_name` says which signal raised it
    (None: an abort request), so that one lost in a callback is delivered again (`interrupts`)."""

    def __init__(self, message: str, signal_name: str | None = None) -> None:
        super().__init__(message)
        self.signal_name = signal_name


class PolicyFault(Exception):
    """The policy asked for something that cannot be sent (NaN or infinite velocity)."""


@dataclass
class _Log:
    t_s: list[float] = field(default_factory=list)
    angle_deg: list[float] = field(default_factory=list)
    weight_tick_g: list[float] = field(default_factory=list)
    weight_g: list[float] = field(default_factory=list)
    omega_model_deg_s: list[float] = field(default_factory=list)
    omega_cmd_deg_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)
    true_poured_g: list[float] = field(default_factory=list)  # only on a rig that knows the truth
    raw_t: list[np.ndarray] = field(default_factory=list)
    raw_g: list[np.ndarray] = field(default_factory=list)


class _Loop:
    """The state of one pour; `run()` drives it through its phases."""

    def __init__(
        self,
        rig: Rig,
        policy: Policy,
        task: PourTask,
        config: LoopConfig,
        on_tick: Callable[[TickRecord], None] | None,
        abort: AbortFlag | None,
    ) -> None:
        self.rig, self.policy, self.task, self.cfg = rig, policy, task, config
        self.on_tick, self.abort = on_tick, abort
        self.dt = 1.0 / config.rate_hz
        self.log = _Log()
        self.filter = CausalWeightFilter()
        self.tare_g = math.nan
        self.truth: KnowsTruth | None = rig if isinstance(rig, KnowsTruth) else None
        self.truth0_g = 0.0  # received before the pour (the truth is relative to the start)
        self.tick_g = 0.0
        self.t0 = 0.0
        self.slip = 0.0  # schedule shift after an overrun
        self.i = 0
        self.angle = 0.0
        self.guard_tripped_at = math.nan
        self.stall_tripped_at = math.nan
        self.pour_ticks = 0
        self.omega_sent = 0.0  # the last velocity command: what the motor keeps doing during a stall
        self.late_ticks = 0
        self.late_in_a_row = 0
        self.max_drift_deg = 0.0  # the largest |omega| x lateness of a late tick
        self.last_sample_at = 0.0  # rig-clock time of the last tick with a scale sample
        self.answered_at = math.nan  # rig-clock time of the last tick the rig completed
        self.return_deadline = math.nan  # set when the return upright starts; a retry keeps it

    # -- one tick -----------------------------------------------------------------------
    def _tick(self, phase: str, choose: Callable[[float, float], tuple[float, float]]) -> None:
        """Wait for tick i, read, filter, ask `choose(angle, weight)` for (omega_model, omega_cmd), send."""
        if self.abort is not None and self.abort.is_set():
            raise PourInterrupted(getattr(self.abort, "reason", "") or "aborted by the operator")
        clock = self.rig.clock
        scheduled = self.t0 + self.slip + self.i * self.dt
        clock.sleep_until(scheduled)
        lateness = clock.lateness(scheduled)  # the host's lateness: recorded and shown
        uncontrolled = clock.now() - scheduled  # how long the rig ran on past its tick
        reading = self.rig.read()
        # What the receiver really holds at the same instant (NaN where only the scale knows).
        true_g = self.truth.received_g() - self.truth0_g if self.truth is not None else math.nan
        self._keep_raw(reading.weight_t_s, reading.weight_g)
        if phase == "pour":  # returning upright needs no scale: a silent one must not stop the return
            self._check_scale(len(reading.weight_g), scheduled)
        self.tick_g = tick_mean(reading.weight_g, self.tick_g + self.tare_g) - self.tare_g
        weight = self.filter.update(self.tick_g)
        self.angle = reading.angle_deg
        omega_model, omega_cmd = choose(self.angle, weight)
        if phase == "pour" and not math.isfinite(omega_model):
            raise PolicyFault(f"the policy returned {omega_model} at tick {self.i}")
        omega_cmd = self._limit(omega_cmd)
        self.rig.command_velocity(omega_cmd)
        drifted = abs(self.omega_sent) * uncontrolled
        self.omega_sent = omega_cmd
        if uncontrolled > self.cfg.overrun_s:
            # Only the policy's motion is faulted on: returning and holding upright are the safe actions.
            self._late(uncontrolled, drifted, may_fault=phase == "pour")
        else:
            self.late_in_a_row = 0
        self.answered_at = clock.now()
        t_s = scheduled - self.t0
        log = self.log
        log.t_s.append(t_s)
        log.angle_deg.append(self.angle)
        log.weight_tick_g.append(self.tick_g)
        log.weight_g.append(weight)
        log.omega_model_deg_s.append(omega_model)
        log.omega_cmd_deg_s.append(omega_cmd)
        log.lateness_s.append(lateness)
        if self.truth is not None:
            log.true_poured_g.append(true_g)
        if self.on_tick is not None:
            self.on_tick(TickRecord(self.i, t_s, phase, self.angle, self.tick_g, weight, omega_model, omega_cmd,
                                    lateness))
        self.i += 1

    def _check_scale(self, n_samples: int, now: float) -> None:
        """A scale that stopped sending would leave the loop pouring blind: fault after `scale_silent_s`."""
        if n_samples:
            self.last_sample_at = now
        elif now - self.last_sample_at > self.cfg.scale_silent_s:
            raise RigFault(f"the scale sent nothing for {now - self.last_sample_at:.1f} s",
                           hint="check the scale cable, its power and its output mode")

    def _late(self, late_s: float, drifted_deg: float, *, may_fault: bool) -> None:
        """A tick that started `late_s` late, after the motor ran on for `drifted_deg`: count it, or fault."""
        self.slip += late_s  # re-anchor the schedule so that the next ticks are on time again
        self.late_ticks += 1
        self.late_in_a_row += 1
        self.max_drift_deg = max(self.max_drift_deg, drifted_deg)
        if not may_fault:
            return
        hint = "close other programs, or check the rig connection latency"
        if drifted_deg > self.cfg.max_drift_deg:
            raise RigFault(f"control loop overrun: tick {self.i} started {late_s * 1000:.0f} ms late and the "
                           f"angle may have drifted {drifted_deg:.1f} deg (limit {self.cfg.max_drift_deg:g})",
                           hint=hint)
        if self.late_in_a_row >= self.cfg.max_overruns:
            raise RigFault(f"control loop overrun: {self.late_in_a_row} ticks in a row started over "
                           f"{self.cfg.overrun_s * 1000:.0f} ms late", hint=hint)

    def _limit(self, omega: float) -> float:
        if not math.isfinite(omega):
            return 0.0
        omega = max(-self.cfg.max_speed_deg_s, min(self.cfg.max_speed_deg_s, omega))
        if (omega > 0 and self.angle >= self.cfg.max_angle_deg) or (omega < 0 and self.angle <= self.cfg.min_angle_deg):
            return 0.0
        return omega

    def _keep_raw(self, t: np.ndarray, g: np.ndarray) -> None:
        if len(t):  # (the rig hands over arrays of their own; `raw` makes them relative to t0 once)
            self.log.raw_t.append(t)
            self.log.raw_g.append(g)

    def raw(self) -> tuple[np.ndarray, np.ndarray]:
        """Every raw sample kept: times since t0 (the tare window at negative times) and grams."""
        log = self.log
        if not log.raw_t:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(log.raw_t).astype(float) - self.t0, np.concatenate(log.raw_g).astype(float)

    # -- phases -------------------------------------------------------------------------
    def tare(self) -> None:
        """Average the still scale before the pour; its raw samples are kept (negative times)."""
        clock = self.rig.clock
        self.rig.command_velocity(0.0)
        start = clock.now()
        clock.sleep_until(start + self.cfg.tare_s)
        reading = self.rig.read()
        self.t0 = clock.now()
        self.last_sample_at = self.t0
        self._keep_raw(reading.weight_t_s, reading.weight_g)
        if self.truth is not None:
            self.truth0_g = self.truth.received_g()
        if len(reading.weight_g) == 0:
            raise RigFault("the scale sent no reading", hint="check the scale cable, port and baud rate")
        window = reading.weight_t_s >= reading.weight_t_s[-1] - self.cfg.tare_s
        self.tare_g = float(np.mean(reading.weight_g[window]))
        self.angle = reading.angle_deg

    def pour(self) -> str:
        """Step the policy until the container is back upright. Returns the status reason ("" if ok)."""
        self.policy.reset(self.task)
        started = False
        target = self.task.target_g
        stall = StallDetector(target, rate_hz=self.cfg.rate_hz) if self.cfg.stall_guard else None

        def choose(angle: float, weight: float) -> tuple[float, float]:
            t = self.i * self.dt
            omega = float(self.policy.step(Observation(t_s=t, angle_deg=angle, weight_g=weight)))
            # The guards protect, they do not pour: the overshoot guard trips only on a policy that
            # still tilts forward past the target, the stall guard only on one that hovers (the
            # detector sees the angle standing still). A policy turning back at its own speed is
            # never overruled. Once tripped they latch: the container only turns back.
            if stall is not None and stall.update(angle, weight) and math.isnan(self.stall_tripped_at):
                self.stall_tripped_at = t
            if self.cfg.guard and weight >= target and omega > 0 and math.isnan(self.guard_tripped_at):
                self.guard_tripped_at = t
            if math.isnan(self.stall_tripped_at) and math.isnan(self.guard_tripped_at):
                return omega, omega
            return omega, min(omega, -self.cfg.return_speed_deg_s)

        while True:
            self._tick("pour", choose)
            started = started or self.angle > self.cfg.started_deg
            if started and self.angle <= self.cfg.upright_deg:
                self.pour_ticks = self.i
                return ""
            if self.i * self.dt >= self.cfg.timeout_s:
                self.pour_ticks = self.i
                # (the return to upright follows: the reason says why the pour ended, not where it is)
                return f"{TIMEOUT_PREFIX}: the pour had not ended after {self.cfg.timeout_s:g} s: turned back upright"

    def return_upright(self) -> None:
        """Drive back to upright (from either side) at the return speed, slowing in the last degrees.

        Late ticks are counted, never a fault here. A failing rig call (a lost reply, a tripped bus
        watchdog, a sensor gone) is tried again on the next tick; the first such error is raised
        once the container is upright, so the trial still says what went wrong. The return gives
        up only on a rig that has not answered for `unreachable_s`, or after `return_timeout_s`
        (a blocked motor).
        """
        def choose(angle: float, weight: float) -> tuple[float, float]:
            speed = min(self.cfg.return_speed_deg_s, max(5.0, 4.0 * abs(angle)))
            return math.nan, -math.copysign(speed, angle)

        clock = self.rig.clock
        if math.isnan(self.return_deadline):
            self.return_deadline = clock.now() + self.cfg.return_timeout_s
            self.answered_at = clock.now()  # the rig gets the whole `unreachable_s` from here
        first_error: Exception | None = None
        while abs(self.angle) > self.cfg.upright_deg:
            if clock.now() >= self.return_deadline:
                raise RigFault("the container did not return upright",
                               hint="check the motor: it may be blocked or not answering")
            try:
                self._tick("return", choose)
            except PourInterrupted:
                raise
            except Exception as e:  # any rig or driver error: the container must still come back
                self.i += 1  # the tick's slot is used up: the next try waits for the next tick
                if clock.now() - self.answered_at > self.cfg.unreachable_s:
                    raise
                first_error = first_error or e
        self.rig.stop()
        if first_error is not None:
            raise first_error

    def settle(self) -> bool:
        """Hold upright until the scale is steady. Returns whether it settled in time."""
        def hold(angle: float, weight: float) -> tuple[float, float]:
            return math.nan, 0.0

        start = self.i
        window = max(2, int(self.cfg.settle_window_s * self.cfg.rate_hz))
        min_ticks = int(self.cfg.settle_min_s * self.cfg.rate_hz)
        max_ticks = int(self.cfg.settle_timeout_s * self.cfg.rate_hz)
        while True:
            self._tick("settle", hold)
            n = self.i - start
            if n >= max(min_ticks, window):
                recent = self.log.weight_tick_g[-window:]
                if max(recent) - min(recent) <= self.cfg.settle_tolerance_g:
                    return True
            if n >= max_ticks:
                return False

    def final_weight(self, t: np.ndarray, g: np.ndarray) -> float:
        """Mean raw reading (`raw`) over the settle window, minus the tare: the poured mass."""
        end = t[-1]
        return float(np.mean(g[t >= end - self.cfg.settle_window_s])) - self.tare_g


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into `PourInterrupted` for the duration of a pour (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        name = interrupts.name_of(signum)
        interrupts.note(name)  # the command ends with that signal's exit code once the trial is written
        raise PourInterrupted(interrupts.MESSAGES[name], signal_name=name)

    # A signal someone chose to ignore stays ignored (a pool worker's: its parent decides when to stop).
    previous = {signum: os_signal.signal(signum, handler) for signum in interrupts.TERMINATING
                if os_signal.getsignal(signum) is not os_signal.SIG_IGN}
    try:
        yield
    finally:
        for signum, old in previous.items():
            os_signal.signal(signum, old)


def pour(
    rig: Rig,
    policy: Policy,
    task: PourTask,
    *,
    config: LoopConfig | None = None,
    on_tick: Callable[[TickRecord], None] | None = None,
    abort: AbortFlag | None = None,
    kind: str = "eval",
    seed: int = 0,
) -> Trial:
    """Run one pour on a connected rig. Always ends upright with the motor stopped.

    Returns the trial to write; its `status` is ok, aborted (operator, Ctrl-C, SIGTERM,
    timeout) or fault (a device failed), with the reason.
    """
    cfg = config or LoopConfig()
    loop = _Loop(rig, policy, task, cfg, on_tick, abort)
    started_at = now_iso()
    status, reason, settled, timed_out = Status.OK, "", False, False
    measured = False  # the settle phase ran to its end: only then is there a poured amount
    with _sigterm_interrupts():
        try:
            loop.tare()
            reason = loop.pour()
            if reason:
                status, timed_out = Status.ABORTED, True
            loop.return_upright()
            settled = loop.settle()
            measured = True
        except (PourInterrupted, KeyboardInterrupt) as e:
            status, reason, timed_out = Status.ABORTED, str(e) or "interrupted (Ctrl-C)", False
            _recover(loop, cfg)
        except RigFault as e:
            status, reason, timed_out = Status.FAULT, f"{e}" + (f" — {e.hint}" if e.hint else ""), False
            _recover(loop, cfg)
        except PolicyFault as e:
            status, reason = "fault", str(e)
            _recover(loop, cfg)
        except Exception as e:  # a policy or driver bug must still leave the container upright
            status, reason, timed_out = Status.FAULT, f"{type(e).__name__}: {e}", False
            _recover(loop, cfg)
        finally:
            _safe_stop(rig)
    if status != Status.OK and abs(loop.angle) > cfg.upright_deg:  # the rig stopped answering, or a blocked motor
        reason = f"{reason}; {NOT_UPRIGHT} (last read at {loop.angle:.1f} deg): bring it upright by hand"
    trial = _trial(loop, task, policy, rig, kind, seed, started_at, status, reason, settled, timed_out, measured)
    if trial.status == Status.OK and trial.poured_g > implausible_above_g(task.initial_g):
        trial.status = Status.FAULT  # (an ok pour: there is no reason to keep)
        trial.status_reason = (f"the scale read {trial.poured_g:.0f} g poured, more than the {task.initial_g:.0f} g "
                               f"the source held: a pinned or miscalibrated scale, or a wrong initial amount")
    return trial


def implausible_above_g(initial_g: float) -> float:
    """More poured than this from `initial_g` is not a pour but a scale gone wrong (a pinned load cell
    read 19,746 g from a 400 g bottle, as a good pour that training would have used)."""
    return 1.25 * initial_g + 20.0


def _recover(loop: _Loop, cfg: LoopConfig) -> None:
    """After an abort or fault: bring the container upright if the rig still answers.

    A second Ctrl-C (or SIGTERM) during recovery is ignored until the container is upright:
    stopping halfway would leave it tilted and pouring. Any other error from the return means
    the rig cannot be reached or the motor is blocked: closing the rig (torque off) is all that
    is left. The return's deadline is kept across the tries, so this ends.
    """
    if not loop.pour_ticks:
        loop.pour_ticks = loop.i
    loop.abort = None
    while True:
        try:
            loop.return_upright()
            return
        except (KeyboardInterrupt, PourInterrupted):
            continue
        except Exception:
            return


def _safe_stop(rig: Rig) -> None:
    with suppress(Exception):
        rig.stop()


def _calibration_text(rig: Rig) -> str:
    """The trial's `calibration`: the coefficients, as JSON, of the fit the raw samples are in grams of
    ("" when they are as the scale read them)."""
    coefficients = getattr(rig, "calibration_coefficients", ())
    return json.dumps(list(coefficients)) if coefficients else ""


def _trial(
    loop: _Loop,
    task: PourTask,
    policy: Policy,
    rig: Rig,
    kind: str,
    seed: int,
    started_at: str,
    status: Status,
    reason: str,
    settled: bool,
    timed_out: bool,
    measured: bool,
) -> Trial:
    log = loop.log
    raw_t, raw_g = loop.raw()
    # Without the settle phase the last samples are of the pour or the return: no result, not a stale one.
    poured = loop.final_weight(raw_t, raw_g) if measured and log.t_s and not math.isnan(loop.tare_g) else math.nan
    # The truth at the last tick, which is the end of the settle window on a finished pour.
    true_poured = log.true_poured_g[-1] if log.true_poured_g else math.nan
    lateness = np.asarray(log.lateness_s) if log.lateness_s else np.zeros(1)
    c = task.container
    return Trial(
        kind=kind,
        rig=rig.kind,
        container=c.id,
        H_mm=c.H_mm,
        D_mm=c.D_mm,
        material=task.material.id,
        density_g_per_ml=task.material.density_g_per_ml,
        initial_g=task.initial_g,
        target_g=task.target_g,
        poured_g=poured,
        policy=policy.name,
        model=policy.model_id,
        seed=seed,
        started_at=started_at,
        duration_s=loop.pour_ticks / loop.cfg.rate_hz,
        status=status,
        status_reason=reason,
        t_s=np.asarray(log.t_s),
        angle_deg=np.asarray(log.angle_deg),
        weight_tick_g=np.asarray(log.weight_tick_g),
        weight_g=np.asarray(log.weight_g),
        omega_model_deg_s=np.asarray(log.omega_model_deg_s),
        omega_cmd_deg_s=np.asarray(log.omega_cmd_deg_s),
        weight_raw_g=raw_g,
        weight_raw_t_s=raw_t,
        true_poured_g=true_poured,
        true_poured_tick_g=np.asarray(log.true_poured_g, dtype=float),
        pour_ticks=loop.pour_ticks,
        tare_g=loop.tare_g,
        settled=settled,
        guard=loop.cfg.guard,
        guard_tripped_s=loop.guard_tripped_at,
        stall_guard=loop.cfg.stall_guard,
        stall_tripped_s=loop.stall_tripped_at,
        tick_late_p99_ms=float(np.percentile(lateness, 99) * 1000),
        tick_late_max_ms=float(lateness.max() * 1000),
        timed_out=timed_out,
        extra={
            "scale": getattr(rig, "scale_class", ""),  # sim: the scale class; hardware: its wire protocol
            "calibration": _calibration_text(rig),
            "late_ticks": loop.late_ticks,  # ticks later than the overrun bound that did not fault the pour
            "late_max_drift_deg": round(loop.max_drift_deg, 3),
            "twin": getattr(rig, "twin", ""),  # the twin the simulated rig behaved as ("" for none)
        },
    )
