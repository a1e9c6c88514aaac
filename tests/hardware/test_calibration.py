"""Scale calibration: the fit, the procedure on the simulated scale, storing it, drift, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from pourcli import calibration as cal
from pourcli.cli import record as record_cli
from pourcli.containers import load_library
from pourcli.errors import BadInput
from pourcli.rig.config import ScaleCalibration, load_rig_config
from pourcli.rig.sim import SimRig
from pourcli.task import PourTask


@pytest.fixture
def rig_config(tmp_path, monkeypatch):
    path = tmp_path / "rig.toml"
    monkeypatch.setenv("POUR_RIG_CONFIG", str(path))
    return path


def _sim(seed: int = 1, calibration=None) -> SimRig:
    lib = load_library()
    rig = SimRig(PourTask(lib.container("red-cup"), lib.material("water"), 1.0, math.nan), seed=seed,
                 calibration=calibration)
    rig.connect()
    return rig


def _placer(rig: SimRig):
    placed = [0.0]

    def place(mass_g: float) -> None:
        rig.place_on_scale(mass_g - placed[0])
        placed[0] = mass_g

    return place


def _point(mass: float, raw: float, std: float = 0.3, n: int = 1000) -> cal.Point:
    return cal.Point(mass, cal.Measurement(raw, std, n, 1.0))


def test_fit_recovers_a_known_quadratic_response():
    # raw = r0 + m (1 + 0.01 m / 450): the inverse is close to a quadratic
    r0 = 200.0
    masses = [100.0, 200.0, 300.0, 450.0]
    tare = _point(0.0, r0)
    points = [_point(m, r0 + m * (1 + 0.01 * m / 450)) for m in masses]
    report = cal.fit_response(tare, points, ScaleCalibration())
    assert report.chosen.model == "quadratic"
    assert report.quadratic.rms_g < 0.05 < report.linear.rms_g < report.before.rms_g
    assert float(report.chosen.calibration.apply(r0)) == pytest.approx(0.0, abs=1e-6)


def test_linear_is_kept_when_the_curvature_is_within_the_noise():
    tare = _point(0.0, 10.0)
    points = [_point(m, 10.0 + 1.02 * m + 0.001 * (-1) ** i) for i, m in enumerate((100.0, 200.0, 300.0))]
    report = cal.fit_response(tare, points, ScaleCalibration())
    assert report.chosen.model == "linear" and report.linear.rms_g < 0.01


def test_calibrating_the_simulated_scale_takes_out_its_nonlinearity(rig_config):
    rig = _sim()
    report = cal.calibrate(cal.RigScale(rig), [100.0, 200.0, 400.0], _placer(rig))
    assert report.before.max_abs_g > 3.0  # the raw ~1% nonlinearity at 400 g
    assert report.chosen.model == "quadratic" and report.chosen.rms_g < 0.15
    cal.store(report, "sim")
    apply = cal.load_calibration("sim")
    assert apply is not None and "quadratic" in load_rig_config(rig_config).sim_calibrations["ft-sensor"].note
    # A new rig with the stored calibration reads a 300 g mass (not used in the fit) within 0.3 g.
    checked = _sim(seed=2, calibration=apply)
    source = cal.RigScale(checked)
    place = _placer(checked)
    empty = cal.measure(source).mean
    place(300.0)
    assert cal.measure(source).mean - empty == pytest.approx(300.0, abs=0.3)


def test_no_stored_calibration_means_none(rig_config):
    assert cal.load_calibration("sim") is None


def test_a_fit_that_does_not_improve_keeps_the_calibration_in_use(rig_config):
    rig = _sim()
    first = cal.calibrate(cal.RigScale(rig), [100.0, 200.0, 400.0], _placer(rig))
    assert first.improves
    rig2 = _sim()
    again = cal.calibrate(cal.RigScale(rig2), [100.0, 200.0, 400.0], _placer(rig2), current=first.chosen.calibration)
    assert not again.improves and again.improvement_g <= again.floor_g
    assert "the stored calibration is kept: the" in again.kept_note("the stored calibration")


def test_calibrating_again_checks_the_calibration_and_keeps_it(pour_cli, workspace):
    """A second `pour calibrate` with the same masses was exit 2, "does not improve the residuals",
    without the residuals: checking a good calibration is no bad input."""
    args = ("calibrate", "--mass", "100", "--mass", "200", "--mass", "500")
    code, out, err = pour_cli(*args)
    assert code == 0 and "stored in" in out, err
    stored = (workspace / "rig.toml").read_text()
    code, out, err = pour_cli(*args, "--json")
    doc = json.loads(out)
    assert code == 0 and doc["stored"] is None and doc["kept"].startswith("the stored calibration is kept"), err
    assert doc["before"]["rms_g"] < 0.1 and (workspace / "rig.toml").read_text() == stored
    code, out, err = pour_cli(*args)
    assert code == 0 and "residuals (g)" in out and "nothing stored" in out


def test_a_reading_that_never_settles_is_refused():
    rig = _sim()
    rule = cal.SettleRule(tolerance_g=0.001, timeout_s=2.0)
    with pytest.raises(cal.CalibrationError, match="never settled"):
        cal.calibrate(cal.RigScale(rig), [100.0], _placer(rig), rule=rule)


@pytest.mark.parametrize("masses", [[], [0.0], [-5.0], [100.0, 100.0], [float("nan")], [1e9]])
def test_bad_masses_are_refused(masses):
    with pytest.raises(cal.CalibrationError):
        cal.check_masses(masses)


def test_a_mass_that_reads_lighter_is_refused():
    tare = _point(0.0, 100.0)
    with pytest.raises(cal.CalibrationError, match="not above"):
        cal.fit_response(tare, [_point(100.0, 200.0), _point(200.0, 150.0)], ScaleCalibration())


def test_a_fit_no_scale_could_have_is_never_stored():
    """Raw readings in micrograms per count (a wrong unit): a gain of 1e-6 g would read as almost nothing."""
    tare = _point(0.0, 0.0)
    with pytest.raises(cal.CalibrationError, match="is no scale's .*nothing stored"):
        cal.fit_response(tare, [_point(100.0, 1e8)], ScaleCalibration())


def test_drift_over_300_s_like_the_paper():
    rig = _sim(seed=3)
    d = cal.record_drift(cal.RigScale(rig), cal.LBF_G, 300.0, _placer(rig))
    assert d.duration_s == pytest.approx(300.0, abs=0.1) and len(d.means_g) == 300
    assert 0.0 < d.peak_to_peak_g < 10.0  # paper: ~0.01 lbf (4.5 g)
    assert 0.1 < d.noise_g < 1.0
    assert math.isfinite(d.drift_g) and math.isfinite(d.slope_g_per_min)


def test_summarize_drift_sees_a_linear_trend():
    t = np.arange(0, 100, 0.001)
    d = cal.summarize_drift(100.0, t, 100.0 + 0.01 * t)  # 0.6 g/min
    assert d.slope_g_per_min == pytest.approx(0.6, rel=1e-3)
    assert d.drift_g == pytest.approx(0.9, abs=0.02)  # last 10 s mean - first 10 s mean
    assert d.noise_g < 0.01


def _app() -> typer.Typer:
    app = typer.Typer()
    record_cli.register(app)
    return app


def test_cli_calibrate_json_stores_the_fit(rig_config):
    result = CliRunner().invoke(_app(), ["calibrate", "--mass", "100", "--mass", "250", "--mass", "450", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["chosen"] == "quadratic" and doc["stored"] == str(rig_config)
    assert len(doc["points"]) == 4 and doc["linear"]["rms_g"] > doc["quadratic"]["rms_g"]
    assert load_rig_config(rig_config).sim_calibrations["ft-sensor"].coefficients == tuple(doc["coefficients"])


@pytest.mark.parametrize("args", [["--mass", "0"], [], ["--drift", "3"], ["--rig", "moon", "--mass", "5"],
                                  ["--mass", "100", "--tolerance", "-1"]])
def test_cli_calibrate_bad_input_stores_nothing(rig_config, args):
    result = CliRunner().invoke(_app(), ["calibrate", *args])
    assert isinstance(result.exception, BadInput)
    assert not rig_config.exists()
