"""The truth of a simulated pour: what the receiver really got, per tick and settled, beside the scale."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from pourcli.containers import load_library
from pourcli.control import LoopConfig, pour
from pourcli.policy.baselines import make_baseline
from pourcli.rig.base import KnowsTruth, Rig, RigReading
from pourcli.rig.sim import SimRig
from pourcli.sessions import TRUTH_DATASET, read_trial, write_trial
from pourcli.task import PourTask


def red_cup_task(initial_ml: float = 400.0, target_ml: float = 150.0) -> PourTask:
    lib = load_library()
    water = lib.material("water")
    return PourTask(lib.container("red-cup"), water, water.to_grams(initial_ml), water.to_grams(target_ml))


class ScaleOnlyRig:
    """The simulated rig seen through the `Rig` protocol alone, as a hardware rig is: no truth."""

    kind = "sim"

    def __init__(self, rig: SimRig) -> None:
        self._rig = rig
        self.clock = rig.clock

    def connect(self) -> None:
        self._rig.connect()

    def read(self) -> RigReading:
        return self._rig.read()

    def command_velocity(self, omega_deg_s: float) -> None:
        self._rig.command_velocity(omega_deg_s)

    def stop(self) -> None:
        self._rig.stop()

    def close(self) -> None:
        self._rig.close()

    def __enter__(self) -> ScaleOnlyRig:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def pour_switch_slow(rig_of=lambda rig: rig, seed: int = 1):
    task = red_cup_task()
    sim = SimRig(task, seed=seed)
    rig = rig_of(sim)
    with rig:
        trial = pour(rig, make_baseline("switch-slow"), task, config=LoopConfig())
    return trial, sim


def test_the_sim_records_what_the_receiver_really_got_per_tick_and_settled() -> None:
    trial, sim = pour_switch_slow()
    assert isinstance(sim, KnowsTruth)
    assert trial.status == "ok", trial.status_reason
    truth = trial.true_poured_tick_g
    assert len(truth) == trial.n_ticks
    assert truth[0] == pytest.approx(0.0, abs=1e-9)  # relative to the start: nothing landed yet
    assert np.all(np.diff(truth) >= -1e-9)  # mass only ever lands
    assert trial.true_poured_g == truth[-1] == pytest.approx(sim.truth().received_g, abs=1e-9)
    # the scale, once settled, agrees with it only within its own error
    assert abs(trial.poured_g - trial.true_poured_g) < 3.0


def test_the_truth_is_written_and_read_back(tmp_path) -> None:
    trial, _ = pour_switch_slow()
    path = write_trial(tmp_path, trial)
    with h5py.File(path) as f:
        assert f.attrs["true_poured_g"] == trial.true_poured_g
        assert f[TRUTH_DATASET].shape == (trial.n_ticks,)
    back = read_trial(path)
    assert back.true_poured_g == trial.true_poured_g
    np.testing.assert_array_equal(back.true_poured_tick_g, trial.true_poured_tick_g)
    assert "true_poured_g" not in back.extra  # a typed field, not an extra attribute


def test_a_trial_written_before_the_truth_existed_still_reads(tmp_path) -> None:
    trial, _ = pour_switch_slow()
    path = write_trial(tmp_path, trial)
    with h5py.File(path, "r+") as f:  # as the store wrote trials before the truth existed
        del f.attrs["true_poured_g"]
        del f[TRUTH_DATASET]
    back = read_trial(path)
    assert math.isnan(back.true_poured_g)
    assert len(back.true_poured_tick_g) == 0
    assert back.poured_g == trial.poured_g


def test_a_rig_without_truth_has_the_scale_alone(tmp_path) -> None:
    trial, _ = pour_switch_slow(ScaleOnlyRig)
    assert isinstance(ScaleOnlyRig(SimRig(red_cup_task())), Rig)
    assert not isinstance(ScaleOnlyRig(SimRig(red_cup_task())), KnowsTruth)
    assert trial.status == "ok" and math.isfinite(trial.poured_g)
    assert math.isnan(trial.true_poured_g) and len(trial.true_poured_tick_g) == 0
    path = write_trial(tmp_path, trial)
    with h5py.File(path) as f:
        assert math.isnan(f.attrs["true_poured_g"])  # said, not left out: this rig had no truth
        assert TRUTH_DATASET not in f
    assert math.isnan(read_trial(path).true_poured_g)


def test_run_json_reports_the_truth_beside_the_scale(pour_cli) -> None:
    code, out, err = pour_cli("run", "--target", "150", "--seed", "1", "--policy", "switch-slow", "--json")
    assert code == 0, err
    doc = json.loads(out)
    trial = read_trial(doc["trial"])
    density = trial.density_g_per_ml
    assert doc["true_poured_ml"] == pytest.approx(trial.true_poured_g / density, abs=0.006)
    assert doc["true_error_ml"] == pytest.approx(doc["true_poured_ml"] - doc["target_ml"], abs=0.02)
    assert doc["true_poured_g"] == pytest.approx(trial.true_poured_g, abs=0.006)
    assert doc["poured_ml"] == pytest.approx(trial.poured_g / density, abs=0.006)  # the scale's, as before
    assert doc["true_poured_ml"] != doc["poured_ml"]


def test_run_human_output_shows_the_truth_and_the_scale(pour_cli) -> None:
    code, out, _ = pour_cli("run", "--target", "120", "--seed", "2", "--policy", "switch-slow")
    assert code == 0
    trial_path = out.split("trial:")[1].split()[0]
    trial = read_trial(trial_path)
    line = " ".join(out.split())
    # The line prints the summary's values, already rounded to 0.01 mL.
    assert f"poured {round(trial.true_poured_g / trial.density_g_per_ml, 2):.1f} mL" in line
    assert f"scale read {round(trial.poured_g / trial.density_g_per_ml, 2):.1f} mL" in line
