"""`pour eval`: scored against the truth on the sim with the scale's figure beside it; guard off by default."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pourcli.evaluate import EvalRow
from pourcli.pouring import PourResult
from pourcli.sessions import Status, read_trial


def result(target: float, poured: float, true_poured: float = math.nan) -> PourResult:
    return PourResult(initial=400.0, target=target, poured=poured, duration_s=5.0, status=Status.OK,
                      status_reason="", unit="mL", seed=0, trial="t", true_poured=true_poured)


def test_a_row_is_scored_against_the_truth_with_the_scale_beside_it() -> None:
    row = EvalRow("red-cup", "water", "pid", "mL",
                  [result(100, 103, 101), result(150, 146, 149), result(80, 80.5, 83)])
    assert row.scored_against == "truth"
    assert row.mu_e == pytest.approx(np.mean([1, 1, 3]))
    assert row.sigma_e == pytest.approx(np.std([1, 1, 3], ddof=1))
    assert row.mu_e_scale == pytest.approx(np.mean([3, 4, 0.5]))
    assert row.sigma_e_scale == pytest.approx(np.std([3, 4, 0.5], ddof=1))
    doc = row.to_json()
    assert doc["scored_against"] == "truth" and doc["mu_e"] == pytest.approx(5 / 3, abs=1e-3)
    assert doc["mu_e_scale"] == pytest.approx(2.5, abs=1e-3)
    assert doc["pours"][0]["true_error"] == 1 and doc["pours"][0]["error"] == 3


def test_a_row_counts_the_pours_a_guard_ended_or_that_timed_out() -> None:
    """Issue 14: the stall guard is a safety net, and its trips are counted in every report."""
    from dataclasses import replace

    plain = result(100, 101, 100)
    row = EvalRow("red-cup", "rice", "M0", "g", [plain, replace(plain, stall_tripped=True),
                                                 replace(plain, stall_tripped=True), replace(plain, timed_out=True),
                                                 replace(plain, guard_tripped=True)])
    doc = row.to_json()
    assert (doc["n_stall_tripped"], doc["n_timed_out"], doc["n_guard_tripped"]) == (2, 1, 1)
    assert [p["stall_tripped"] for p in doc["pours"]] == [False, True, True, False, False]


def test_without_truth_the_scale_is_the_score() -> None:
    row = EvalRow("red-cup", "water", "pid", "mL", [result(100, 103), result(150, 146)])
    assert row.scored_against == "scale"
    assert row.mu_e == row.mu_e_scale == pytest.approx(3.5)
    assert row.to_json()["pours"][0]["true_poured"] is None


def eval_json(pour_cli, *flags: str) -> dict:
    code, out, err = pour_cli("eval", "--policy", "switch-fast", "--pours", "2", "--json", *flags)
    assert code == 0, err
    return json.loads(out)


def test_eval_scores_the_truth_and_measures_without_the_guard_by_default(pour_cli, tmp_path) -> None:
    doc = eval_json(pour_cli, "--plot", str(tmp_path / "eval.png"))
    assert doc["guard"] is False and doc["scored_against"] == "truth"
    assert (tmp_path / "eval.png").stat().st_size > 0
    (row,) = doc["results"]
    trials = [read_trial(p["trial"]) for p in row["pours"]]
    assert all(t.guard is False for t in trials)
    targets = [p["target"] for p in row["pours"]]
    true_errors = [abs(t.true_poured_g / t.density_g_per_ml - x) for t, x in zip(trials, targets, strict=True)]
    scale_errors = [abs(t.poured_g / t.density_g_per_ml - x) for t, x in zip(trials, targets, strict=True)]
    assert row["mu_e"] == pytest.approx(np.mean(true_errors), abs=1e-3)
    assert row["mu_e_scale"] == pytest.approx(np.mean(scale_errors), abs=1e-3)
    assert row["mu_e"] != row["mu_e_scale"]


def test_eval_guard_flag_measures_with_the_guard(pour_cli) -> None:
    doc = eval_json(pour_cli, "--guard")
    assert doc["guard"] is True
    assert all(read_trial(p["trial"]).guard is True for p in doc["results"][0]["pours"])
    assert eval_json(pour_cli, "--no-guard")["guard"] is False  # the old spelling still works


def test_eval_table_says_how_it_measured(pour_cli, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    code, out, err = pour_cli("eval", "--policy", "switch-fast", "--pours", "2")
    assert code == 0, err
    assert "guard off" in out and "against the truth" in out
    assert "μe (scale)" in out and "σe (scale)" in out
    assert "guard · stall · timeout" in out


def test_a_repeated_option_adds_to_the_list_rather_than_replacing_it(pour_cli) -> None:
    code, out, err = pour_cli("eval", "--policy", "switch-fast", "--policy", "pid,switch-slow", "--pours", "1",
                              "--containers", "red-cup", "--containers", "glass", "--json")
    assert code == 0, err
    rows = [(r["container"], r["policy"]) for r in json.loads(out)["results"]]
    assert rows == [(c, p) for c in ("red-cup", "glass") for p in ("switch-fast", "pid", "switch-slow")]
