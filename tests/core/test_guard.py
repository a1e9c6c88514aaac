"""The guards protect, they do not pour: a policy turning back is never overruled."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.control import LoopConfig, pour
from pourcli.policy.base import Observation
from pourcli.policy.baselines import make_baseline
from pourcli.rig.sim import SimRig
from pourcli.task import PourTask


def red_cup_task() -> PourTask:
    lib = load_library()
    water = lib.material("water")
    return PourTask(lib.container("red-cup"), water, water.to_grams(400.0), water.to_grams(150.0))


def run(policy, config: LoopConfig, seed: int = 1):
    task = red_cup_task()
    with SimRig(task, seed=seed) as rig:
        trial = pour(rig, policy, task, config=config)
    return trial


def pour_ticks(trial) -> np.ndarray:
    return ~np.isnan(trial.omega_model_deg_s)


@pytest.mark.parametrize(("name", "backward"), [("switch-slow", -7.5), ("switch-fast", -30.0)])
def test_the_guard_never_changes_a_policy_that_turns_back(name: str, backward: float) -> None:
    guarded = run(make_baseline(name), LoopConfig(guard=True))
    assert guarded.status == "ok", guarded.status_reason
    assert math.isnan(guarded.guard_tripped_s) and math.isnan(guarded.stall_tripped_s)
    policy = pour_ticks(guarded)
    np.testing.assert_array_equal(guarded.omega_cmd_deg_s[policy], guarded.omega_model_deg_s[policy])
    past_target = policy & (guarded.weight_g >= guarded.target_g)
    assert past_target.sum() > 10 and np.all(guarded.omega_cmd_deg_s[past_target] == backward)  # e.g. -7.5 survives
    # and so the pour is the very one without the guard
    bare = run(make_baseline(name), LoopConfig(guard=False))
    np.testing.assert_array_equal(bare.omega_cmd_deg_s, guarded.omega_cmd_deg_s)
    assert bare.poured_g == guarded.poured_g


class Relapse:
    """Turns back at the target like switch-slow, then after 0.5 s tilts forward again."""

    name, model_id = "relapse", ""

    def reset(self, task: PourTask) -> None:
        self.target, self.reached_s = task.target_g, math.nan

    def step(self, obs: Observation) -> float:
        if math.isnan(self.reached_s) and obs.weight_g >= self.target:
            self.reached_s = obs.t_s
        if math.isnan(self.reached_s):
            return 20.0
        return -7.5 if obs.t_s < self.reached_s + 0.5 else 10.0


def test_the_guard_takes_over_a_policy_that_tilts_forward_past_the_target() -> None:
    trial = run(Relapse(), LoopConfig(guard=True))
    assert trial.status == "ok", trial.status_reason
    tripped = trial.guard_tripped_s
    policy = pour_ticks(trial)
    reached = trial.t_s[np.argmax(policy & (trial.weight_g >= trial.target_g))]
    assert tripped == pytest.approx(reached + 0.5, abs=1.5 / 60)  # at the relapse, not at the target
    # Half a tick either side: the stored tick times and the trip time are computed apart (float).
    turning_back = policy & (trial.t_s < tripped - 0.5 / 60)
    np.testing.assert_array_equal(trial.omega_cmd_deg_s[turning_back], trial.omega_model_deg_s[turning_back])
    after = policy & (trial.t_s > tripped - 0.5 / 60)
    assert np.all(trial.omega_model_deg_s[after] == 10.0)  # what the policy wanted is kept
    assert np.all(trial.omega_cmd_deg_s[after] <= -LoopConfig().return_speed_deg_s)  # latched: brought back
    # without the guard the relapse pours on
    bare = run(Relapse(), LoopConfig(guard=False, timeout_s=8.0))
    assert math.isnan(bare.guard_tripped_s)
    assert bare.poured_g > trial.poured_g + 20


def test_m0_halting_short_of_where_red_beans_slide_is_brought_back_not_left_until_the_timeout() -> None:
    """M0 pours beans as water: with 210 g in the red cup it stops near 79 deg, where nothing slides."""
    from pourcli.learn.registry import load_model

    lib = load_library()
    task = PourTask(lib.container("red-cup"), lib.material("red-beans"), 210.0, 32.0)
    with SimRig(task, seed=2007) as rig:  # `pour eval --materials red-beans --seed 2`, its 8th pour
        trial = pour(rig, load_model("M0").policy(), task, config=LoopConfig(guard=False))
    assert trial.status == "ok" and not trial.timed_out
    assert trial.poured_g < 5.0 and 4.5 < trial.stall_tripped_s < 20.0  # stood still 4.5 s, not 30
