"""Recording demonstrations: the plan, the trials written, the operator's choices, a crash, data quality."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from pourcli import sessions
from pourcli.cli import record as record_cli
from pourcli.cli import trials as trials_cli
from pourcli.containers import load_library
from pourcli.errors import BadInput
from pourcli.record.demonstrators import SyntheticDemonstrator
from pourcli.record.loop import DemoResult, record
from pourcli.record.plans import DemoPlan, plan_demos
from pourcli.trial_quality import session_summary, trial_flags


def test_plan_has_the_paper_dataset_shape():
    plans = plan_demos(284, seed=0)
    lib = load_library()
    counts = Counter(p.container for p in plans)
    assert len(counts) == 9 and set(counts.values()) <= {31, 32}
    assert all(lib.container(c).training for c in counts)
    for p in plans:
        cap = lib.container(p.container).capacity_ml
        assert 0.39 * cap <= p.initial <= 0.91 * cap
        assert 0.14 * p.initial <= p.target < p.initial
    # grouped by container: the operator changes container once per block
    changes = sum(1 for a, b in zip(plans, plans[1:], strict=False) if a.container != b.container)
    assert changes == 8
    assert plan_demos(284, seed=0) == plans
    assert plan_demos(284, seed=1) != plans


@pytest.mark.parametrize("kwargs", [dict(n=0), dict(n=3, containers=["nope"]), dict(n=3, containers=["mug", "mug"]),
                                    dict(n=3, material="lava")])
def test_plan_rejects_bad_input(kwargs):
    with pytest.raises(BadInput):
        plan_demos(**kwargs)


def _record(name: str, n: int = 3, seed: int = 4, **kw):
    plans = plan_demos(n, containers=["red-cup", "tall-glass"], seed=seed)
    return record(plans, SyntheticDemonstrator(seed=seed), sessions.resolve_session(name, create=True), **kw)


def test_recording_writes_demo_trials_and_is_deterministic():
    a, b = _record("a"), _record("b")
    ta, tb = sessions.session_trials(a.session), sessions.session_trials(b.session)
    assert len(ta) == 3 and [t.path.name for t in ta] == ["0001-demo.h5", "0002-demo.h5", "0003-demo.h5"]
    for x, y in zip(ta, tb, strict=True):
        assert x.kind == "demo" and x.status == "ok" and x.guard is False and x.stall_guard is False
        assert x.initial_g > x.poured_g > 0 and np.isfinite(x.target_g)
        assert len(x.weight_raw_g) > 10 * x.n_ticks  # the 1 kHz raw stream is kept
        assert x.poured_g == y.poured_g and x.target_g == y.target_g
        np.testing.assert_array_equal(x.angle_deg, y.angle_deg)
        np.testing.assert_array_equal(x.weight_raw_g, y.weight_raw_g)
    doc = a.as_dict()
    assert doc["n_recorded"] == 3 and doc["error_stats"]["mean"] is not None and not doc["stopped"]


def test_no_guard_takes_over_a_demonstrators_hand(workspace):
    """Of the 284 demos of M0's recipe the stall guard ended one (plan 250, sports bottle) at 225 g,
    a return nobody made, where the person went on pouring to 270 g."""
    plan = plan_demos(284, seed=0)[250]
    report = record([plan], SyntheticDemonstrator(seed=0), sessions.resolve_session("hand", create=True))
    (trial,) = sessions.session_trials(report.session)
    assert not trial.stall_guard and not np.isfinite(trial.stall_tripped_s)
    assert trial.poured_g > 260 and trial.status == "ok"


class ScriptedOperator:
    """Skips the second demo, redoes the first once, stops before the fourth."""

    def __init__(self) -> None:
        self.redone = False

    def before(self, plan: DemoPlan, previous: DemoPlan | None) -> str:
        return {1: "skip", 3: "stop"}.get(plan.index, "go")

    def after(self, result: DemoResult) -> str:
        if result.plan.index == 0 and not self.redone:
            self.redone = True
            return "redo"
        return "keep"


def test_operator_can_skip_redo_and_stop():
    report = _record("op", n=5, operator=ScriptedOperator())
    files = sessions.list_trials(report.session)
    assert [f.name for f in files] == ["0001-demo.h5", "0002-demo.h5"]
    assert report.skipped == [1] and report.stopped == "stopped by the operator"
    assert len(report.discarded) == 1 and report.discarded[0].parent.name == "discarded"
    kept = sessions.session_trials(report.session)
    assert [t.extra["attempt"] for t in kept] == [1, 0]
    assert [t.extra["plan_index"] for t in kept] == [0, 2]


def test_a_killed_session_keeps_every_finished_demo(workspace):
    script = textwrap.dedent("""
        from pourcli import sessions
        from pourcli.record.demonstrators import SyntheticDemonstrator
        from pourcli.record.loop import record
        from pourcli.record.plans import plan_demos
        record(plan_demos(400, seed=2), SyntheticDemonstrator(seed=2), sessions.resolve_session("crash", create=True))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env=os.environ | {"POUR_HOME": str(workspace)})
    folder = workspace / "sessions" / "crash"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not folder.is_dir() or len(sessions.list_trials(folder)) < 3):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # a crash: no cleanup at all
    proc.wait()
    finished = sessions.list_trials(folder)
    assert 3 <= len(finished) < 400
    for t in sessions.session_trials(folder):
        assert t.kind == "demo" and t.status == "ok"


def test_flags_and_session_summary():
    report = _record("q", n=2)
    trials = sessions.session_trials(report.session)
    assert all(trial_flags(t) == [] for t in trials)
    bad = trials[0]
    bad.settled = False
    bad.poured_g += 25.0
    flags = trial_flags(bad)
    assert any("never settled" in f for f in flags) and any("disagrees" in f for f in flags)
    summary = session_summary(trials)
    assert summary["n_demos"] == 2 and summary["n_flagged"] == 1
    assert summary["containers"] == ["red-cup", "tall-glass"]
    assert summary["poured_g"][0] <= summary["poured_g"][1]


def _app() -> typer.Typer:
    app = typer.Typer()
    record_cli.register(app)
    trials_cli.register(app)
    return app


def test_cli_record_then_sessions_json():
    runner = CliRunner()
    result = runner.invoke(_app(), ["record", "--n", "2", "--containers", "mug", "--seed", "3", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["n_recorded"] == 2 and doc["seed"] == 3 and doc["demos"][0]["container"] == "mug"
    listing = json.loads(runner.invoke(_app(), ["sessions", "--json"]).stdout)
    demos = next(s for s in listing if s["session"] == "demos")
    assert demos["n_demos"] == 2 and demos["containers"] == ["mug"] and len(demos["duration_s"]) == 2
    shown = json.loads(runner.invoke(_app(), ["show", doc["demos"][0]["trial"], "--json"]).stdout)
    assert shown["flags"] == [] and shown["settled"] is True


def test_cli_record_takes_every_use_of_a_repeated_containers_option():
    result = CliRunner().invoke(_app(), ["record", "--n", "2", "--containers", "mug", "--containers", "jar",
                                         "--seed", "3", "--json"])
    assert result.exit_code == 0, result.output
    assert [d["container"] for d in json.loads(result.stdout)["demos"]] == ["mug", "jar"]


@pytest.mark.parametrize("args", [["--n", "0"], ["--demonstrator", "robot"], ["--containers", "nope"]])
def test_cli_record_bad_input_raises_bad_input(args):
    result = CliRunner().invoke(_app(), ["record", *args])
    assert isinstance(result.exception, BadInput)


@pytest.mark.slow
def test_full_284_demo_dataset():
    plans = plan_demos(284, seed=0)
    report = record(plans, SyntheticDemonstrator(seed=0), sessions.resolve_session("paper", create=True))
    doc = report.as_dict()
    assert doc["n_ok"] == 284
    assert 8.0 <= doc["error_stats"]["mean"] <= 17.0
    assert doc["duration_s"]["min"] >= 2.5 and doc["duration_s"]["max"] <= 9.5
    assert session_summary(sessions.session_trials(report.session))["n_flagged"] == 0
