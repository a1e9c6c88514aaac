"""The digital twin: parameters onto the simulated rig, the replay, a small fit, the CLI and its bad input.

The long proof against the hardware emulators is tests/test_twin_real_rig.py (slow).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from pourcli import sessions
from pourcli.containers import load_library
from pourcli.control import pour
from pourcli.policy.baselines import make_baseline
from pourcli.rig.sim.scale import SCALE_CLASSES, SimScale
from pourcli.task import PourTask
from pourcli.twin import store
from pourcli.twin.params import TwinParams
from pourcli.twin.replay import LoadTrace, scale_reading
from pourcli.twin.rig import TwinRig

LIB = load_library()
CUP, WATER = LIB.container("red-cup"), LIB.material("water")
DEFAULTS = TwinParams.defaults(CUP, WATER)
# A rig unlike the default: a sharper lip, a slow balance with a delay, 50 readings a second.
TRUE = replace(TwinParams.defaults(CUP, WATER, "lab-balance"), lip_cd=0.6, capillary_mm=3.4, scale_natural_hz=5.0,
               scale_damping=0.8, scale_filter_tau_s=0.03, scale_delay_s=0.1, scale_rate_hz=50.0, scale_noise_g=0.02)


def record_pours(session: str, params: TwinParams, amounts: list[tuple[float, float]], twin: str = "truth") -> None:
    folder = sessions.resolve_session(session, create=True)
    for k, (initial, target) in enumerate(amounts):
        task = PourTask(CUP, WATER, WATER.to_grams(initial), WATER.to_grams(target))
        with TwinRig(task, params, twin, container=CUP.id, material=WATER.id, seed=k) as rig:
            trial = pour(rig, make_baseline("switch-fast"), task, seed=k)
        sessions.write_trial(folder, trial)


def test_params_map_onto_the_simulated_rig():
    t = replace(TRUE, drop_mm=150.0, motor_lag_s=0.07)
    task = t.task(PourTask(CUP, WATER, 300.0, 100.0))
    assert task.container.lip_cd == 0.6 and task.container.profile_mm == CUP.profile_mm
    assert task.material.capillary_length_mm == pytest.approx(3.4)
    config = t.rig_config()
    assert (config.drop_mm, config.motor.lag_s, config.scale.natural_hz, config.scale.noise_g) == (150.0, 0.07, 5.0,
                                                                                                   0.02)
    assert config.scale.filter_tau_s == (0.03, 0.03, 0.03) and config.scale.link.fixed_s == 0.1
    assert config.scale.rate_hz == 50.0 and config.scale.name == "lab-balance"
    assert DEFAULTS.lip_cd == CUP.lip_cd and DEFAULTS.capillary_mm == pytest.approx(WATER.capillary_length_mm)
    assert TwinParams.from_json(json.loads(json.dumps(t.to_json()))) == pytest.approx(t)


@pytest.mark.parametrize("scale_class", list(SCALE_CLASSES))
def test_the_fit_s_scale_model_is_the_simulated_scale(scale_class):
    load = np.concatenate((np.full(1000, 120.0), np.linspace(120, 220, 1500), np.full(1500, 220.0)))
    t = (np.arange(len(load)) + 1) * 0.001
    params = replace(TwinParams.defaults(CUP, WATER, scale_class), scale_delay_s=0.05)
    stamps, expected, _ = SimScale(params.scale_spec(noise=False), np.random.default_rng(0), 120.0).sample(load, 3.9)
    got = scale_reading(LoadTrace(t, load), params, stamps)
    # the model takes the link's mean wait and the mean over an update period: on the 67 g/s ramp
    # the adapter's latency timer and the output grid are worth up to +-15 ms
    assert np.max(np.abs(got - expected)) < 1.0
    # before the trace began the platform stood at rest: a reading from then is the first one
    assert scale_reading(LoadTrace(t, load), params, np.array([-0.5]))[0] == pytest.approx(expected[0], abs=1e-3)


def test_fit_recovers_a_rig_and_predicts_held_out_pours(pour_cli, workspace):
    record_pours("real", TRUE, [(300, 60), (300, 90), (280, 70)])
    code, out, err = pour_cli("twin", "fit", "real", "--container", "red-cup", "--out", "rig1", "--json",
                              "--plot", str(workspace / "fit.png"))
    assert code == 0, err
    doc = json.loads(out)  # one JSON document on stdout, the progress went to stderr
    p = doc["params"]
    assert p["lip_cd"] == pytest.approx(0.6, abs=0.05)
    assert p["scale_class"] == "lab-balance"
    assert p["scale_rate_hz"] == pytest.approx(50.0, rel=0.05)
    held = doc["report"]["held_out"]
    assert len(held) == 1 and doc["report"]["train_trials"] == 2
    assert abs(held[0]["twin"]["final_error_ml"]) < 1.0
    assert held[0]["twin"]["trace_rms_g"] < held[0]["default"]["trace_rms_g"]
    assert (workspace / "twins" / "rig1" / "fit.png").is_file() and (workspace / "fit.png").is_file()
    trials = doc["trials"]
    assert len(trials) == 3 and all(len(t["sha256"]) == 64 for t in trials)
    assert store.load("rig1").params.lip_cd == pytest.approx(p["lip_cd"])

    code, out, _ = pour_cli("twin", "list", "--json")
    assert code == 0 and [t["name"] for t in json.loads(out)] == ["rig1"]
    code, out, _ = pour_cli("twin", "show", "rig1")
    assert code == 0 and "lip discharge coefficient" in out and "Held-out" in out


EMPTY_REPORT = {"train_trials": 0, "held_out_trials": 0, "motor_lag_identified": False, "held_out": [],
                "held_out_summary": {"default": {"max_abs_final_error_ml": None},
                                     "twin": {"max_abs_final_error_ml": None}}}


def write_twin(name: str, params: TwinParams) -> None:
    store.save(name, {"container": "red-cup", "material": "water", "created_at": sessions.now_iso(),
                      "params": params.to_json(), "defaults": DEFAULTS.to_json(), "trials": [], "report": EMPTY_REPORT})


def test_run_on_a_twin_says_so_in_the_trial(pour_cli):
    write_twin("slow-balance", TRUE)
    code, out, err = pour_cli("run", "--target", "60", "--initial", "300", "--policy", "switch-fast", "--seed", "1",
                              "--twin", "slow-balance", "--json")
    assert code == 0, err
    on_twin = sessions.read_trial(json.loads(out)["trial"])
    code, out, _ = pour_cli("run", "--target", "60", "--initial", "300", "--policy", "switch-fast", "--seed", "1",
                            "--json")
    default = sessions.read_trial(json.loads(out)["trial"])
    assert on_twin.extra["twin"] == "slow-balance" and default.extra["twin"] == ""
    raw_t = on_twin.weight_raw_t_s
    assert (len(raw_t) - 1) / (raw_t[-1] - raw_t[0]) == pytest.approx(50.0, rel=0.02)  # the twin's 50 Hz balance
    assert on_twin.poured_g > default.poured_g + 2  # the delayed balance lets it over-pour

    code, _, err = pour_cli("run", "--target", "60", "--twin", "nope")
    assert code == 2 and "no twin 'nope'" in err
    code, _, err = pour_cli("run", "--target", "60", "--twin", "slow-balance", "--rig", "hardware")
    assert code == 2 and "--twin needs the simulated rig" in err
    code, _, err = pour_cli("run", "--target", "60", "--twin", "slow-balance", "--scale", "load-cell")
    assert code == 2 and "brings its own scale" in err


def test_practice_and_synthetic_demos_on_a_twin(pour_cli):
    write_twin("slow-balance", TRUE)
    code, out, err = pour_cli("practice", "--n", "1", "--twin", "slow-balance",
                              "--session", "p", "--json")
    assert code == 0, err
    trial = sessions.session_trials(sessions.resolve_session("p"))[0]
    assert trial.extra["twin"] == "slow-balance"
    # the reports name the twin's scale, as its trials do, not the default simulator's
    assert json.loads(out)["scale"] == trial.extra["scale"] == TRUE.scale_class != "ft-sensor"
    code, out, err = pour_cli("eval", "--policy", "switch-fast", "--pours", "1", "--twin", "slow-balance", "--json")
    assert code == 0 and json.loads(out)["scale"] == TRUE.scale_class, err
    code, out, err = pour_cli("record", "--n", "1", "--containers", "red-cup", "--twin", "slow-balance",
                              "--session", "d", "--seed", "3", "--json")
    assert code == 0, err
    assert sessions.session_trials(sessions.resolve_session("d"))[0].extra["twin"] == "slow-balance"
    code, _, err = pour_cli("record", "--demonstrator", "hardware", "--yes", "--twin", "slow-balance")
    assert code == 2 and "synthetic demonstrator only" in err


def test_a_twin_poured_on_what_it_was_not_fitted_on_says_so(pour_cli):
    write_twin("cup-rig", TRUE)  # fitted on the red cup with water
    code, _, err = pour_cli("run", "--target", "60", "--initial", "300", "--policy", "switch-fast",
                            "--twin", "cup-rig", "--json")
    assert code == 0 and "was fitted on" not in err
    code, _, err = pour_cli("run", "--target", "60", "--initial", "300", "--policy", "switch-fast",
                            "--container", "glass", "--twin", "cup-rig", "--json")
    assert code == 0, err
    assert "note: twin cup-rig was fitted on the red-cup with water; pouring glass · water" in err
    code, _, err = pour_cli("eval", "--policy", "switch-fast", "--pours", "1", "--containers", "red-cup,glass",
                            "--materials", "water,oil", "--twin", "cup-rig", "--json")
    assert code == 0, err
    assert "pouring glass · oil, glass · water, red-cup · oil," in err
    code, _, err = pour_cli("run", "--target", "60", "--container", "teapot", "--twin", "cup-rig")
    assert code == 2 and "note:" not in err and "teapot" in err and err.count("\n") == 1


def no_twin_written(workspace) -> bool:
    folder = workspace / "twins"
    return not folder.exists() or not any(folder.iterdir())


def test_bad_input_is_one_line_exit_2_and_writes_nothing(pour_cli, workspace):
    record_pours("real", TRUE, [(300, 60), (300, 90)])
    record_pours("glass", TRUE, [(300, 60)])
    # trials of another container
    code, out, err = pour_cli("twin", "fit", "real", "--container", "glass", "--out", "x")
    assert code == 2 and err.count("\n") == 1 and "another container (red-cup)" in err and out == ""
    # a session named twice would be fitted and held out at once
    code, out, err = pour_cli("twin", "fit", "real", "real", "--container", "red-cup", "--out", "x")
    assert code == 2 and err.count("\n") == 1 and "session real is named twice" in err
    # no usable raw weight data: a session whose trials lost their raw stream
    broken = sessions.resolve_session("broken", create=True)
    for path in sessions.list_trials(sessions.resolve_session("real")):
        target = broken / path.name
        target.write_bytes(path.read_bytes())
        with h5py.File(target, "r+") as f:
            del f["weight_raw_g"], f["weight_raw_t_s"]
            f["weight_raw_g"], f["weight_raw_t_s"] = np.zeros(0), np.zeros(0)
    code, _, err = pour_cli("twin", "fit", "broken", "--container", "red-cup", "--out", "x")
    assert code == 2 and err.count("\n") == 1 and "no usable raw weight data" in err
    empty = sessions.resolve_session("empty", create=True)
    code, _, err = pour_cli("twin", "fit", str(empty), "--container", "red-cup", "--out", "x")
    assert code == 2 and "no usable raw weight data" in err
    # a plot that cannot be written is refused before the fit (it failed after it, the twin saved)
    for plot, words in (("/nonexistent/dir/x.png", "does not exist"), ("fit.pdf", "must end in .png")):
        code, _, err = pour_cli("twin", "fit", "real", "--container", "red-cup", "--out", "x", "--plot", plot)
        assert code == 2 and words in err
    assert not Path("/nonexistent/dir").exists()
    # a fit that does not converge within its budget
    code, _, err = pour_cli("twin", "fit", "real", "--container", "red-cup", "--out", "x", "--max-evaluations", "4")
    assert code == 1 and err.strip().endswith("give it more with --max-evaluations") and "did not converge" in err
    assert no_twin_written(workspace)
    # an existing twin is never overwritten
    write_twin("taken", TRUE)
    code, _, err = pour_cli("twin", "fit", "real", "--container", "red-cup", "--out", "taken")
    assert code == 2 and "exists" in err
    code, _, err = pour_cli("twin", "show", "nope")
    assert code == 2 and "no twin 'nope'" in err


def test_a_twin_folder_without_its_file_or_with_impossible_values_is_one_line(pour_cli, workspace):
    (workspace / "twins" / "empty").mkdir(parents=True)  # (its lookup used to recurse until a RecursionError)
    write_twin("good", TRUE)
    for name, edit in (("negative-cd", {"lip_cd": -1.0}), ("no-rate", {"scale_rate_hz": 0.0}),
                       ("nan-noise", {"scale_noise_g": float("nan")})):
        write_twin(name, TRUE)
        path = workspace / "twins" / name / "twin.json"
        doc = json.loads(path.read_text())
        doc["params"].update(edit)
        path.write_text(json.dumps(doc))
    code, out, err = pour_cli("run", "--target", "60", "--twin", "empty", "--json")
    assert code == 2 and "twin 'empty' is broken: " in err and "twin.json is not a file" in err  # as listed
    assert len(err.strip().splitlines()) == 1
    assert json.loads(out)["exit_code"] == 2
    for name, words in (("negative-cd", "lip_cd = -1 is outside"), ("no-rate", "scale_rate_hz = 0 is outside"),
                        ("nan-noise", "scale_noise_g = nan is outside")):
        code, _, err = pour_cli("run", "--target", "60", "--twin", name)
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    code, out, _ = pour_cli("twin", "list", "--json")
    rows = {r["name"]: r for r in json.loads(out)}
    assert "error" not in rows["good"] and rows["empty"]["error"] == "no twin.json"
    assert "lip_cd = -1 is outside" in rows["negative-cd"]["error"]  # listed as broken, not hidden


@pytest.mark.parametrize(("edit", "words"), [
    (lambda doc: doc.update(trials=None), "trials is not a list"),
    (lambda doc: doc["report"].update(held_out=[{"trial": "a"}]), "missing report.held_out[0].recorded_g"),
    (lambda doc: doc["report"]["held_out_summary"].update(twin=3), "report.held_out_summary.twin is not an object"),
    (lambda doc: doc.update(container=5), "container holds 5"),
    (lambda doc: doc["defaults"].pop("lip_cd"), "missing parameters: lip_cd"),
    (lambda doc: doc.pop("report"), "missing report"),
])
def test_a_hand_edited_twin_file_is_listed_as_broken_and_refused_in_one_line(pour_cli, workspace, edit, words):
    write_twin("edited", TRUE)
    path = workspace / "twins" / "edited" / "twin.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    code, out, err = pour_cli("twin", "list", "--json")
    assert code == 0 and words in json.loads(out)[0]["error"], out
    for args in (("twin", "show", "edited"), ("run", "--target", "60", "--twin", "edited")):
        code, _, err = pour_cli(*args)
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err


def test_a_twin_shows_a_figure_that_was_not_finite_as_n_a(pour_cli):
    write_twin("empty-report", TRUE)
    code, out, err = pour_cli("twin", "show", "empty-report")
    assert code == 0 and "default n/a mL, twin n/a mL" in out, err
