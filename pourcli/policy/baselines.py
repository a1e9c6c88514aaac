"""Baseline policies from the paper's table "Results of pouring with MPC or Switch Controller",
and the synthetic human panel it compares with.

Switch controllers pour at a constant forward velocity until the target is reached, then turn
back at a constant velocity (paper: omega_1 = +20/-30 deg/s, omega_2 = +5/-7.5 deg/s). `pid`
closes a PID loop on the weight error and turns back once the target is reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pourcli.policy.base import Observation, Policy
from pourcli.policy.human import HumanPanel
from pourcli.task import PourTask


@dataclass
class SwitchPolicy:
    """The paper's switch controller: a constant forward speed until the target, then a constant backward one."""

    independent_pours = True  # reset clears all its state: pours may run side by side (pour_pool)

    name: str
    forward_deg_s: float
    backward_deg_s: float
    model_id: str = ""

    def reset(self, task: PourTask) -> None:
        self._target = task.target_g
        self._reached = False

    def step(self, obs: Observation) -> float:
        self._reached = self._reached or obs.weight_g >= self._target
        return self.backward_deg_s if self._reached else self.forward_deg_s


@dataclass
class PidPolicy:
    """omega = Kp e + Ki int(e) + Kd de/dt on the weight error e = target - f(t) (grams).

    The forward speed is clipped so the container tilts toward the flow and then hovers
    where the flow matches the shrinking error; once the target is reached it turns back.
    """

    independent_pours = True  # reset clears all its state: pours may run side by side (pour_pool)

    name: str = "pid"
    kp: float = 0.4  # deg/s per g
    ki: float = 0.02  # deg/s per g*s
    kd: float = 0.6  # deg/s per g/s: brakes on the flow rate
    max_forward_deg_s: float = 25.0
    backward_deg_s: float = -30.0
    model_id: str = ""

    def reset(self, task: PourTask) -> None:
        self._target = task.target_g
        self._integral = 0.0
        self._last_error = math.nan
        self._last_t = 0.0
        self._reached = False

    def step(self, obs: Observation) -> float:
        error = self._target - obs.weight_g
        self._reached = self._reached or error <= 0
        if self._reached:
            return self.backward_deg_s
        dt = obs.t_s - self._last_t
        derivative = 0.0 if math.isnan(self._last_error) or dt <= 0 else (error - self._last_error) / dt
        self._integral += error * max(dt, 0.0)
        self._last_error, self._last_t = error, obs.t_s
        omega = self.kp * error + self.ki * self._integral + self.kd * derivative
        return max(self.backward_deg_s, min(self.max_forward_deg_s, omega))


BASELINES = {
    "switch-fast": lambda: SwitchPolicy("switch-fast", 20.0, -30.0),
    "switch-slow": lambda: SwitchPolicy("switch-slow", 5.0, -7.5),
    "pid": PidPolicy,
    "human": HumanPanel,  # the synthetic human panel (the paper's human study), for comparison
}


def make_baseline(name: str) -> Policy:
    try:
        return BASELINES[name]()
    except KeyError:
        raise ValueError(f"unknown policy {name!r} (known: {', '.join(BASELINES)})") from None
