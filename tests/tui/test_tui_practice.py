"""`pour practice` / `pour gssp` under the dashboard: a context per pour, the result, abort keeps the run resumable."""

from __future__ import annotations

import threading

import pytest
from helpers import SMALL, practice_files, wait_for

from pourcli import jobs, sessions
from pourcli.containers import load_library
from pourcli.control import TickRecord
from pourcli.gssp import algorithm as gssp
from pourcli.gssp.practice import practice
from pourcli.gssp.state import GsspConfig
from pourcli.learn import registry
from pourcli.live import start
from pourcli.policy.baselines import make_baseline
from pourcli.pouring import Amounts, PourResult, Status, Watch
from pourcli.stream import JobStatus, LiveRecord, PourContext
from pourcli.tui.app import PourDashboard
from pourcli.tui.widgets.status import StatusPanel

AMOUNTS = (Amounts(300.0, 80.0), Amounts(250.0, 120.0))


class Tap:
    """A live job as the dashboard's source, keeping every record it handed out."""

    def __init__(self, live) -> None:
        self.live, self.seen = live, []

    def drain(self) -> list[LiveRecord]:
        out = self.live.drain()
        self.seen += out
        return out

    def abort(self, reason: str = "") -> None:
        self.live.abort(reason)


def test_a_watched_practice_announces_each_pour_with_its_label() -> None:
    lib = load_library()
    sent: list[LiveRecord] = []
    listener = jobs.LiveListener(sent.append, None, "mL")
    listener.stage("", len(AMOUNTS))
    folder = sessions.resolve_session("p", create=True)
    records = practice(make_baseline("switch-slow"), lib.container("red-cup"), lib.material("water"),
                       list(AMOUNTS), session=folder, on_pour=lambda r: listener.pour_done(r, 0, 0),
                       watch=Watch(sent.append, None, listener.label))
    contexts = [r for r in sent if isinstance(r, PourContext)]
    results = [r for r in sent if isinstance(r, PourResult)]
    assert [c.target for c in contexts] == [80.0, 120.0]
    assert contexts[0].label == "practice 1 of 2"
    assert contexts[1].label == f"practice 2 of 2 · mean |e| {abs(records[0].error):.1f} mL"
    # after the last, the mean of both (the screen kept showing practice 1's alone)
    both = (abs(records[0].error) + abs(records[1].error)) / 2
    assert [r.text for r in sent if isinstance(r, JobStatus)] == [f"2 practices · mean |e| {both:.1f} mL"]
    assert [r.poured for r in results] == pytest.approx([r.poured for r in records])
    assert results[1].trial.endswith(records[1].trial)
    ticks = [i for i, r in enumerate(sent) if isinstance(r, TickRecord)]
    assert ticks and sent.index(contexts[1]) > sent.index(results[0])  # ticks of pour 1, then pour 2's context


def test_an_evaluation_stage_reports_its_mean_error_once_its_last_pour_is_in() -> None:
    sent: list[LiveRecord] = []
    listener = jobs.LiveListener(sent.append, None, "mL")
    listener.stage("before: evaluating M0", 2, kind="eval")
    def result(target: float, poured: float, true_poured: float) -> PourResult:
        return PourResult(initial=300.0, target=target, poured=poured, duration_s=8.0, status=Status.OK,
                          status_reason="", unit="mL", seed=0, trial="", true_poured=true_poured)

    first, second = result(80.0, 84.0, 83.0), result(120.0, 118.0, 115.0)  # scored as eval does: the truth
    listener.pour_done(first, 1, 2)
    assert not [r for r in sent if isinstance(r, JobStatus)]  # the next pour's label carries it
    assert listener.label() == "before: evaluating M0 · pour 2 of 2 · mean |e| 3.0 mL"  # the truth, as the end
    listener.pour_done(second, 2, 2)
    assert [r.text for r in sent if isinstance(r, JobStatus)] == ["before: evaluating M0: 2 pours · mean |e| 4.0 mL"]


async def test_practice_in_the_child_shows_a_context_per_pour_and_the_result(base: str) -> None:  # noqa: F811
    folder = sessions.resolve_session("watched", create=True)
    job = jobs.PracticeJob("M0", "red-cup", "water", AMOUNTS, str(folder), seed=1, realtime=False)
    live = start(jobs.practice_job, job, quiet=True)
    tap = Tap(live)
    app = PourDashboard(tap)
    try:
        async with app.run_test(size=(140, 40)) as pilot:
            assert await wait_for(pilot, lambda: app.finished is not None, timeout_s=30.0)
            assert not app.finished.error
            status = app.query_one(StatusPanel).plain
            assert "2 practices · mean |e|" in status and "result" in status and "done" in status
            await pilot.press("q")
    finally:
        live.close()
    labels = [r.label for r in tap.seen if isinstance(r, PourContext)]
    assert [label.split(" · ")[0] for label in labels] == ["practice 1 of 2", "practice 2 of 2"]
    records = live.value()
    assert [r.target for r in records] == [80.0, 120.0] and len(practice_files(folder)) == 2


async def test_space_mid_practice_aborts_the_child_run_upright_with_the_pour_written(base: str) -> None:  # noqa: F811
    folder = sessions.resolve_session("stopped", create=True)
    job = jobs.PracticeJob("M0", "red-cup", "water", AMOUNTS, str(folder), seed=1, realtime=True)
    live = start(jobs.practice_job, job, quiet=True)
    app = PourDashboard(live)
    try:
        async with app.run_test(size=(140, 40)) as pilot:
            assert await wait_for(pilot, lambda: app.trace.n > 30, timeout_s=20.0)  # half a second in (real time)
            await pilot.press("space")
            assert await wait_for(pilot, lambda: app.finished is not None, timeout_s=20.0)
            assert app.result is not None and app.result.status == "aborted"
            await pilot.press("q")
    finally:
        live.close()
    outcome = live.value()
    assert isinstance(outcome, jobs.Stopped) and outcome.reason == "aborted by the operator" and outcome.done == ()
    (trial,) = [sessions.read_trial(p) for p in sessions.list_trials(folder)]  # the aborted pour is written
    assert trial.status == "aborted" and trial.angle_deg[-1] < 5.0  # and it ended upright


def test_abort_in_the_second_practice_keeps_the_first(base: str) -> None:  # noqa: F811
    folder = sessions.resolve_session("second", create=True)
    abort = threading.Event()
    contexts = []

    def send(r: LiveRecord) -> None:
        contexts.extend([r] if isinstance(r, PourContext) else [])
        if len(contexts) == 2 and isinstance(r, TickRecord) and r.i == 30:
            abort.set()

    job = jobs.PracticeJob("M0", "red-cup", "water", AMOUNTS, str(folder), seed=1, realtime=False)
    outcome = jobs.practice_job(job, on_tick=send, abort=abort)
    assert isinstance(outcome, jobs.Stopped) and len(outcome.done) == 1
    trials = [sessions.read_trial(p) for p in sessions.list_trials(folder)]
    assert len(trials) == 2 and trials[1].status_reason == "aborted by the operator"


def test_abort_mid_gssp_leaves_the_run_resumable(base: str) -> None:  # noqa: F811
    folder = sessions.resolve_session("g", create=True)
    gssp.start(GsspConfig(**SMALL, mode="batch", n=3), folder)
    abort = threading.Event()
    sent: list[LiveRecord] = []

    def send(r: LiveRecord) -> None:
        sent.append(r)
        if isinstance(r, PourContext) and r.label.startswith("iteration 1") and "practice 2 of 3" in r.label:
            abort.set()  # the second practice is stopped as it starts

    outcome = jobs.gssp_job(jobs.GsspJob(str(folder), realtime=False), on_tick=send, abort=abort)
    assert isinstance(outcome, jobs.Stopped)
    labels = [r.label for r in sent if isinstance(r, PourContext)]
    assert labels[0] == "before: evaluating M0 · pour 1 of 2"
    assert labels[2] == "iteration 1: practising with M0 · practice 1 of 3"  # a new stage: no error yet
    assert "mean |e|" in labels[1] and "mean |e|" in labels[3]
    stored = gssp.resume(folder)
    assert len(stored.before.pours) == 2 and len(stored.iterations[0].pours) == 1 and not stored.done
    assert len(practice_files(folder)) == 2  # the aborted practice is on disk, not in the state
    state = gssp.run(stored, folder)  # resumes: pours the aborted practice again, fine-tunes, evaluates
    assert state.done and len(state.iterations[0].pours) == 3 and state.new_model == "M1"


def test_fine_tuning_progress_is_streamed_and_abort_stops_it(base: str) -> None:  # noqa: F811
    folder = sessions.resolve_session("ft", create=True)
    # n=4: the tiny model times out on a practice now and then (fine-tuning skips it), and two must remain.
    gssp.start(GsspConfig(**{**SMALL, "epochs": 50}, mode="batch", n=4), folder)
    abort = threading.Event()
    sent: list[LiveRecord] = []

    def send(r: LiveRecord) -> None:
        sent.append(r)
        if isinstance(r, JobStatus) and "epoch" in r.text:
            abort.set()

    outcome = jobs.gssp_job(jobs.GsspJob(str(folder), realtime=False), on_tick=send, abort=abort)
    statuses = [r.text for r in sent if isinstance(r, JobStatus)]
    assert any(s.startswith("fine-tuning M0 -> M1 on") for s in statuses)
    assert isinstance(outcome, jobs.Stopped) and "interrupted" in outcome.reason
    stored = gssp.resume(folder).iterations[0]
    assert stored.fine_tuned == "M1" and registry.load_model("M1").card.metrics["interrupted"]  # kept as it was
    assert not stored.fine_tune_done  # but not as the iteration's model: a resumed run fine-tunes again
