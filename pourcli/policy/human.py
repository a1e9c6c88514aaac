"""Human demonstrators: a synthetic human pourer and a person at the keyboard.

Both are policies stepped by the pour loop, so a demonstration runs on the same rig and through
the same 60 Hz loop as a robot pour; what they "command" is the motion of the pourer's hand.

`SyntheticHuman` is a model of a person, not a controller. It sees the scale display late (its
reaction delay) and a little noisily, feels its own hand's angle, and knows roughly how full the
cup is. It tilts briskly toward where it expects the flow, slows when it gets there, then steers
the flow rate with its wrist (speeding up while far from the target, easing off near it) and turns
back when it judges that what is still coming (the flow rate times its guess of the lag) will
make up the rest. That guess is imperfect per person and per trial, which is where its error
comes from. `HumanTraits` are one person; `draw_people` makes a group of them.
"""

from __future__ import annotations

import math
import os
import select
import sys
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from pourcli.containers import Container
from pourcli.policy.base import Observation
from pourcli.rate import TICK_HZ
from pourcli.task import PourTask


@dataclass(frozen=True)
class HumanTraits:
    """One person's pouring habits."""

    reaction_s: float  # delay between the display and the hand (0.15-0.3 s)
    approach_deg_s: float  # how briskly the cup is tilted toward the expected flow
    creep_deg_s: float  # how slowly it is tilted on once there, until flow is seen
    pace_s: float  # typical time the person lets the flow run
    lag_guess: float  # multiplies the true after-flow lag: < 1 under-anticipates (overshoots)
    lag_spread: float  # trial-to-trial scatter of that guess (log sd)
    aim_bias_g: float  # judged by eye, the person tends to stop this much past the target
    aim_sd_g: float  # and scatters this much about it from trial to trial
    ease_s: float  # the flow is eased off to finish the remaining amount in about this long
    back_deg_s: float  # speed of the backward rotation
    hand_s: float  # time constant of the hand following the intention
    tremor_deg_s: float  # slow wobble of the hand
    wrist_gain: float  # deg/s of tilt per g/s of flow short of the wanted rate


def draw_traits(rng: np.random.Generator) -> HumanTraits:
    return HumanTraits(
        reaction_s=float(rng.uniform(0.15, 0.30)),
        approach_deg_s=float(rng.uniform(25.0, 50.0)),
        creep_deg_s=float(rng.uniform(8.0, 18.0)),
        pace_s=float(rng.uniform(1.8, 4.0)),
        lag_guess=float(np.exp(rng.normal(0.0, 0.15))),
        lag_spread=float(rng.uniform(0.15, 0.30)),
        aim_bias_g=float(rng.normal(0.0, AIM_BIAS_SD_G)),
        aim_sd_g=float(rng.uniform(*AIM_SD_RANGE_G)),
        ease_s=float(rng.uniform(0.6, 1.2)),
        back_deg_s=float(rng.uniform(45.0, 90.0)),
        hand_s=float(rng.uniform(0.08, 0.16)),
        tremor_deg_s=float(rng.uniform(0.5, 2.0)),
        wrist_gain=float(rng.uniform(0.08, 0.16)),
    )


def draw_people(n: int, seed: int) -> list[HumanTraits]:
    """`n` different people, the same ones for the same seed."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9E0]))
    return [draw_traits(rng) for _ in range(n)]


# The lag between the hand and the display that a person's guess scales: the stream's fall,
# the filter's delay and the after-flow while the cup turns back (the reaction delay is added).
BASE_LAG_S = 0.10
# Calibrated to the paper's human study (red cup, shown target: 12.37 +- 9.80 mL absolute error).
AIM_BIAS_SD_G = 5.0
AIM_SD_RANGE_G = (10.0, 14.0)
FLOW_SEEN_G = 2.0  # the display has clearly moved
GIVE_UP_S = 14.0  # a person who sees nothing for this long puts the cup back


def expected_onset_deg(container: Container, volume_ml: float) -> float:
    """Where a person expects the flow to start: the tilted-cylinder estimate from how full it looks."""
    z = np.linspace(0.0, container.H_mm, 400)
    area = math.pi * container.radius_at(z) ** 2
    cumulative = np.concatenate([[0.0], np.cumsum((area[1:] + area[:-1]) / 2 * np.diff(z))]) / 1000.0
    fill_mm = float(np.interp(volume_ml, cumulative, z))
    r = container.lip_radius_mm
    h = container.H_mm
    if fill_mm >= h / 2:
        return math.degrees(math.atan((h - fill_mm) / r))
    return math.degrees(math.atan(h * h / (4.0 * r * max(fill_mm, 1.0))))


class SyntheticHuman:
    """A simulated person pouring to the target shown on the display (see the module docstring)."""

    model_id = ""

    def __init__(self, traits: HumanTraits, seed: int, name: str = "human-synthetic") -> None:
        self.traits, self.name = traits, name
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4A7D]))

    def reset(self, task: PourTask) -> None:
        tr, rng = self.traits, self._rng
        self._target = task.target_g
        volume = task.initial_g / task.material.density_g_per_ml
        # This trial's beliefs and intentions.
        self._onset_deg = expected_onset_deg(task.container, volume) + float(rng.normal(0.0, 6.0))
        self._lag_s = (tr.reaction_s + BASE_LAG_S) * tr.lag_guess * float(np.exp(rng.normal(0.0, tr.lag_spread)))
        flow_s = tr.pace_s * float(np.exp(rng.normal(0.0, 0.2)))
        self._cruise_g_s = max(15.0, task.target_g / flow_s)
        self._aim_g = self._target + float(rng.normal(tr.aim_bias_g, tr.aim_sd_g))
        self._seen: deque[tuple[float, float]] = deque(maxlen=120)  # (t, display reading)
        self._flow_g_s = 0.0
        self._phase = "approach"
        self._wrist = 0.0  # the slowly adjusted tilt rate that holds the flow
        self._omega = 0.0
        self._tremor = 0.0
        self._last_t = 0.0

    def step(self, obs: Observation) -> float:
        tr = self.traits
        dt = max(obs.t_s - self._last_t, 1.0 / TICK_HZ) if self._seen else 1.0 / TICK_HZ
        self._last_t = obs.t_s
        self._seen.append((obs.t_s, obs.weight_g + float(self._rng.normal(0.0, 0.4))))
        shown = self._perceived(obs.t_s - tr.reaction_s)
        earlier = self._perceived(obs.t_s - tr.reaction_s - 0.2)
        rate = (shown - earlier) / 0.2
        self._flow_g_s += (rate - self._flow_g_s) * min(1.0, dt / 0.12)
        intended = self._intend(obs, shown, dt)
        self._omega += (intended - self._omega) * min(1.0, dt / tr.hand_s)
        self._tremor += -self._tremor * dt / 0.3 + tr.tremor_deg_s * math.sqrt(2 * dt / 0.3) * float(
            self._rng.normal()
        )
        return self._omega + (self._tremor if self._phase != "back" else 0.0)

    def _perceived(self, t: float) -> float:
        """The display reading at time `t` (the latest one shown by then)."""
        value = 0.0
        for ts, w in self._seen:
            if ts > t:
                break
            value = w
        return value

    def _intend(self, obs: Observation, shown: float, dt: float) -> float:
        tr = self.traits
        remaining = self._aim_g - shown
        if self._phase == "approach":
            if shown > FLOW_SEEN_G:
                self._phase, self._wrist = "pour", tr.creep_deg_s * 0.5
            elif obs.t_s > GIVE_UP_S:
                self._phase = "back"
            else:
                near = obs.angle_deg >= self._onset_deg - 8.0
                return tr.creep_deg_s if near else tr.approach_deg_s
        if self._phase == "pour":
            if remaining <= self._flow_g_s * self._lag_s or obs.t_s > GIVE_UP_S:
                self._phase = "back"
            else:
                wanted = min(self._cruise_g_s, max(remaining, 0.0) / tr.ease_s)
                short = wanted - self._flow_g_s
                self._wrist = min(40.0, max(-10.0, self._wrist + 0.6 * tr.wrist_gain * short * dt))
                return self._wrist + tr.wrist_gain * short
        return -min(tr.back_deg_s, max(6.0, 5.0 * obs.angle_deg))


# -- the keyboard demonstrator ---------------------------------------------------------------

KEY_HELP = "→/d tilt forward faster · ←/a slower, then back · space hold · enter/b put it back upright"
STEP_DEG_S = 4.0
KEYBOARD_LIMIT_DEG_S = 60.0


class KeyboardHuman:
    """A person tilting the source container from the terminal: keys change the tilt velocity.

    Terminals report key presses, not releases (and over SSH nothing else), so the keys step the
    velocity rather than hold it: each → adds 4 deg/s forward, each ← takes 4 away (past zero it
    tilts back), space holds the angle, enter puts the cup back upright at a steady speed.
    `keys()` returns the keys pressed since the last call (see `TerminalKeys`).
    """

    model_id = ""

    def __init__(self, keys: Callable[[], list[str]], name: str = "human-keyboard") -> None:
        self.keys, self.name = keys, name
        self.omega = 0.0
        self.returning = False

    def reset(self, task: PourTask) -> None:
        self.omega, self.returning = 0.0, False

    def step(self, obs: Observation) -> float:
        for key in self.keys():
            self.press(key)
        if self.returning:
            return -min(KEYBOARD_LIMIT_DEG_S, max(6.0, 5.0 * obs.angle_deg))
        return self.omega

    def press(self, key: str) -> None:
        if key in ("right", "d"):
            self.omega = min(KEYBOARD_LIMIT_DEG_S, self.omega + STEP_DEG_S)
        elif key in ("left", "a"):
            self.omega = max(-KEYBOARD_LIMIT_DEG_S, self.omega - STEP_DEG_S)
        elif key == "space":
            self.omega = 0.0
        elif key in ("enter", "b"):
            self.returning = True


_ESCAPES = {"\x1b[C": "right", "\x1b[D": "left", "\x1bOC": "right", "\x1bOD": "left"}
_SINGLE = {" ": "space", "\r": "enter", "\n": "enter"}


def decode_keys(data: str) -> list[str]:
    """Key names in a chunk of terminal input (arrow escapes, space, enter, letters)."""
    keys, i = [], 0
    while i < len(data):
        seq = data[i : i + 3]
        if seq in _ESCAPES:
            keys.append(_ESCAPES[seq])
            i += 3
            continue
        ch = data[i]
        keys.append(_SINGLE.get(ch, ch.lower()))
        i += 1
    return keys


class TerminalKeys:
    """Key presses from the terminal's stdin in cbreak mode (works over SSH: no global key hooks)."""

    def __init__(self, fd: int | None = None) -> None:
        self.fd = sys.stdin.fileno() if fd is None else fd

    def __call__(self) -> list[str]:
        chunks = []
        while select.select([self.fd], [], [], 0)[0]:
            data = os.read(self.fd, 64)
            if not data:
                break
            chunks.append(data.decode("utf-8", "replace"))
        return decode_keys("".join(chunks))

    @contextmanager
    def cbreak(self) -> Iterator[TerminalKeys]:
        """Keys arrive one by one and are not echoed; the terminal is restored on every exit."""
        import termios
        import tty

        saved = termios.tcgetattr(self.fd)
        try:
            tty.setcbreak(self.fd)
            yield self
        finally:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, saved)


class HumanPanel:
    """The paper's human study as one policy: a panel of synthetic people taking turns, one pour each.

    `pour eval --policy human` compares it with the models and baselines on the same amounts.
    """

    model_id = ""

    def __init__(self, people: int = 4, seed: int = 0, name: str = "human") -> None:
        self.name = name
        panel = draw_people(people, seed)
        self._people = [SyntheticHuman(traits, seed=seed * 1000 + k) for k, traits in enumerate(panel)]
        self._turn = -1

    def reset(self, task: PourTask) -> None:
        self._turn += 1
        self._current.reset(task)

    @property
    def _current(self) -> SyntheticHuman:
        return self._people[self._turn % len(self._people)]

    def step(self, obs: Observation) -> float:
        return self._current.step(obs)
