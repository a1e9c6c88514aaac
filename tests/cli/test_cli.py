"""The `pour` command as a user meets it: output contracts, exit codes, one-line errors."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from pourcli import sessions
from pourcli.pouring import result_of
from pourcli.sessions import read_trial

RUN_FIELDS = {"session", "trial", "container", "material", "target_ml", "poured_ml", "error_ml", "duration_s",
              "model", "status"}


def test_run_json_prints_the_design_fields(pour_cli, workspace):
    code, out, err = pour_cli("run", "--target", "150", "--seed", "1", "--policy", "switch-slow", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc.keys() >= RUN_FIELDS
    assert doc["container"] == "red-cup" and doc["material"] == "water" and doc["status"] == "ok"
    assert doc["target_ml"] == 150
    assert abs(doc["error_ml"] - (doc["poured_ml"] - 150)) < 0.02
    trial = read_trial(doc["trial"])
    assert trial.kind == "eval" and trial.seed == 1
    assert (workspace / "sessions" / "runs").is_dir()


def test_run_human_output(pour_cli):
    code, out, _ = pour_cli("run", "--target", "120", "--seed", "2", "--policy", "switch-slow")
    assert code == 0
    assert "poured" in out and "error" in out and "trial:" in out


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["run", "--target", "0"], "positive"),
        (["run", "--target", "-5"], "positive"),
        (["run", "--target", "abc"], "--target"),
        (["run", "--target", "500", "--initial", "400"], "below the initial"),
        (["run", "--target", "100", "--initial", "5000"], "does not fit"),
        (["run", "--target", "100", "--container", "teapot"], "unknown container"),
        (["run", "--target", "100", "--material", "lava"], "unknown material"),
        (["run", "--target", "100", "--policy", "magic"], "unknown policy"),
        (["run", "--target", "100", "--session", "bad name!"], "invalid session name"),
        (["show", "nowhere.h5"], "no trial file nowhere.h5"),
        (["run"], "--target"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(pour_cli, args, words):
    code, out, err = pour_cli(*args)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert words in lines[0]
    assert "Traceback" not in err


def test_bad_input_writes_nothing(pour_cli, workspace):
    pour_cli("run", "--target", "100", "--container", "teapot")
    assert not (workspace / "sessions").exists() or not any((workspace / "sessions").rglob("*.h5"))


def test_sessions_and_show(pour_cli):
    _, out, _ = pour_cli("run", "--target", "100", "--seed", "3", "--policy", "switch-fast", "--json")
    path = json.loads(out)["trial"]
    code, out, _ = pour_cli("sessions", "--json")
    assert code == 0
    docs = json.loads(out)
    assert docs[0]["session"] == "runs" and docs[0]["n_trials"] == 1
    code, out, _ = pour_cli("show", path, "--json")
    assert code == 0
    shown = json.loads(out)
    assert shown["policy"] == "switch-fast" and shown["n_ticks"] > 60


def test_the_session_listing_keeps_practice_rows_in_their_columns_within_80_characters(pour_cli):
    pour_cli("practice", "--n", "1", "--session", "p", "--json")
    pour_cli("run", "--target", "100", "--policy", "switch-fast", "--json")
    pour_cli("run", "--target", "300", "--policy", "switch-slow", "--timeout", "1", "--json")  # aborted
    code, out, _ = pour_cli("sessions")
    assert code == 0
    lines = out.splitlines()
    header = next(line for line in lines if line.startswith("trial"))
    rows = [line for line in lines if line.startswith("000")]
    assert {row.split()[0] for row in rows} == {"0001-practice.h5", "0001-eval.h5", "0002-eval.h5"}
    assert any(row.endswith("aborted") for row in rows) and len(header) <= 80
    for row in rows:
        assert row.index("red-cup") == header.index("container") and len(row) <= 80


def test_containers_json(pour_cli):
    code, out, _ = pour_cli("containers", "--json")
    assert code == 0
    rows = {r["id"]: r for r in json.loads(out)}
    assert rows["wine-bottle"]["H_mm"] > 250 and rows["red-cup"]["capacity_ml"] > 300


def test_a_pour_that_does_not_end_ok_exits_1(pour_cli):
    # 5 s timeout on a pour the slow switch controller cannot finish in that time
    code, out, err = pour_cli("run", "--target", "300", "--initial", "450", "--policy", "switch-slow", "--seed", "1",
                              "--json", "--timeout", "5")
    assert code == 1, err
    doc = json.loads(out)
    assert doc["status"] == "aborted" and "timeout" in doc["status_reason"]
    # ...and says why on stderr, in one line, as every failing command does (a script reads stderr)
    assert err.strip() == f"pour: aborted: {doc['status_reason']}"
    code, out, err = pour_cli("run", "--target", "300", "--initial", "450", "--policy", "switch-slow", "--seed", "1",
                              "--timeout", "5")
    assert code == 1 and "aborted: timeout" in out and err.strip().startswith("pour: aborted: timeout")


def test_the_reason_of_a_failed_pour_is_printed_as_it_is(capsys):
    """`check [scale] protocol` printed as `check  protocol`: the reason went through rich markup."""
    from pourcli.cli.run import _print_result

    summary = {"unit": "mL", "poured_ml": None, "error_ml": None, "true_poured_ml": None, "true_error_ml": None,
               "status": "fault", "status_reason": "the scale reported an error — check [scale] protocol",
               "model": "", "policy": "pid", "container": "red-cup", "material": "water", "trial": "t.h5"}
    _print_result(summary)
    assert "check [scale] protocol" in capsys.readouterr().out


def test_reasons_and_prompts_print_as_they_are_in_show_and_record(pour_cli, capsys):
    """Rich markup ate "[scale]" from reasons and "[enter]" from the recorder's prompts."""
    from pourcli.cli.record import AnnouncingOperator, TerminalOperator
    from pourcli.record.loop import DemoResult

    code, out, err = pour_cli("run", "--target", "50", "--policy", "switch-fast", "--session", "s1", "--json")
    trial = read_trial(json.loads(out)["trial"])
    trial.status_reason = "the scale reported an error — check [scale] protocol"
    path = sessions.write_trial(trial.path.parent, trial)
    code, out, err = pour_cli("show", str(path))
    assert code == 0 and "check [scale] protocol" in out, err
    result = replace(result_of(trial, "mL"), status_reason="raise [motor] watchdog_ms")
    AnnouncingOperator(1, "mL").after(DemoResult(None, result, trial))
    assert "raise [motor] watchdog_ms" in capsys.readouterr().err
    operator = TerminalOperator(lambda: ["enter"], 1, "mL")
    assert operator._ask("[enter] keep · r redo · q stop", {"enter": "keep"}) == "keep"
    assert "[enter] keep" in capsys.readouterr().err


def test_the_eval_table_piped_is_whole_and_has_no_nan(pour_cli):
    """Piped, the table was cut to 80 columns ("spor…", "cont…") and one pour's σe read "nan mL"."""
    code, out, err = pour_cli("eval", "--policy", "switch-fast", "--pours", "1", "--containers", "sports-bottle")
    assert code == 0, err
    assert "sports-bottle" in out and "guard · stall · timeout" in out and "…" not in out
    assert "nan" not in out and "│ -" in out
