"""Keyboard `pour record` under the dashboard: keys reach the child's `keys()`, prompts are answered by key."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from helpers import wait_for

from pourcli import jobs, sessions
from pourcli.live import start
from pourcli.pouring import PourResult
from pourcli.record.demonstrators import KeyboardDemonstrator
from pourcli.record.operators import PromptOperator
from pourcli.record.plans import DemoPlan, plan_demos
from pourcli.stream import LiveRecord, PourContext, Prompt
from pourcli.tui.app import RecordDashboard


def key_echo_job(n: int, *, on_tick, abort, keys) -> list[str]:
    """Collects the first `n` forwarded keys (polling `keys()` as the pour loop does) and returns them."""
    got: list[str] = []
    deadline = time.monotonic() + 30
    while len(got) < n and not abort.is_set() and time.monotonic() < deadline:
        got += keys()
        time.sleep(0.01)
    return got


async def test_the_dashboard_forwards_the_tilt_and_prompt_keys_to_the_child() -> None:
    pressed = ["right", "d", "left", "a", "space", "enter", "b", "s", "r", "q"]
    live = start(key_echo_job, len(pressed), quiet=True, keys=True)
    app = RecordDashboard(live)
    try:
        async with app.run_test(size=(140, 40)) as pilot:
            for key in pressed:
                await pilot.press(key)
            assert await wait_for(pilot, lambda: app.finished is not None, timeout_s=20.0)
            await pilot.press("q")  # the job is over: q quits
        assert not app.is_running
    finally:
        live.close()
    assert live.value() == ["right", "right", "left", "left", "space", "enter", "enter", "s", "r", "q"]


def _plans(n: int = 2) -> list[DemoPlan]:
    return plan_demos(n, containers=["red-cup"], seed=3)


class ScriptedKeys:
    """`keys()` answering each prompt with its keys once it is shown; during a pour, one tilt key per call."""

    def __init__(self, answers: list[list[str]]) -> None:
        self.answers = list(answers)
        self.pour_keys: list[str] = []
        self.pending = False

    def on_prompt(self) -> None:
        self.pending = True

    def __call__(self) -> list[str]:
        if self.pour_keys:
            return [self.pour_keys.pop(0)]
        if self.pending and self.answers:
            self.pending = False
            return self.answers.pop(0)
        return []


def test_the_prompt_operator_asks_through_the_stream_and_reads_the_answer() -> None:
    sent: list[LiveRecord] = []
    keys = ScriptedKeys([["x", "s"]])

    def send(r: LiveRecord) -> None:
        sent.append(r)
        keys.on_prompt()

    op = PromptOperator(keys, send, None, total=2, unit="mL")
    plan = _plans()[0]
    assert op.before(plan, None) == "skip"  # "x" answers nothing
    assert isinstance(sent[0], Prompt) and sent[0].lines[0] == "demo 1/2" and "s skip" in sent[0].choices
    abort = threading.Event()
    abort.set()
    assert PromptOperator(lambda: [], send, abort, 2, "mL").before(plan, None) == "stop"  # abort: stop


def _record_by_keys(session: str, answers: list[list[str]]) -> tuple[Path, dict, list[LiveRecord]]:
    """(the session, the report, what was streamed) of the keyboard job, its prompts answered by
    `answers` in turn; in each pour 7 x faster (28 deg/s), 2.5 s, then back upright."""
    folder = sessions.resolve_session(session, create=True)
    sent: list[LiveRecord] = []
    keys = ScriptedKeys(answers)

    def send(r: LiveRecord) -> None:
        sent.append(r)
        if isinstance(r, Prompt):
            keys.on_prompt()
        if isinstance(r, PourContext):
            keys.pour_keys = ["right"] * 7 + [""] * 150 + ["enter"]

    abort = threading.Event()
    guard = threading.Timer(60, abort.set)  # a broken prompt ends the test instead of hanging it
    guard.start()
    try:
        doc = jobs.keyboard_record_job(jobs.KeyboardRecordJob(tuple(_plans()), str(folder)), on_tick=send,
                                       abort=abort, keys=keys)
    finally:
        guard.cancel()
    return folder, doc, sent


def test_a_keyboard_demo_in_the_job_is_announced_poured_by_keys_and_kept(workspace) -> None:
    _, doc, sent = _record_by_keys("kb", [["enter"], ["enter"], ["q"]])  # start; pour; keep it; stop before demo 2
    assert doc["n_recorded"] == 1 and doc["stopped"] == "stopped by the operator"
    kinds = [type(r).__name__ for r in sent if type(r).__name__ != "TickRecord"]
    assert kinds == ["Prompt", "PourContext", "PourResult", "Prompt", "Prompt"]
    ctx = next(r for r in sent if isinstance(r, PourContext))
    assert ctx.label == "demo 1 of 2" and ctx.policy == "keyboard"
    result = next(r for r in sent if isinstance(r, PourResult))
    assert result.trial == doc["demos"][0]["trial"] and result.poured > 0  # the keys tilted it: it poured


def test_a_demo_discarded_for_a_redo_is_shown_as_discarded(workspace) -> None:
    """After r (redo) and q the screen still showed the demo as the kept `0001-demo.h5`."""
    folder, doc, sent = _record_by_keys("kb-redo", [["enter"], ["r"], ["q"]])  # start, pour, redo it, stop
    assert doc["n_recorded"] == 0 and not sessions.list_trials(folder)
    first, last = [r for r in sent if isinstance(r, PourResult)]
    assert first.trial == str(folder / "0001-demo.h5")
    moved = Path(last.trial)
    assert moved.parent == folder / "discarded" and moved.name.endswith("0001-demo.h5") and moved.is_file()
    assert last.status_reason == f"discarded for a redo: moved to discarded/{moved.name}"


@pytest.fixture(autouse=True)
def _fast_keyboard_rig(monkeypatch: pytest.MonkeyPatch) -> None:
    """The keyboard demonstrator's rig runs in real time; these tests need no clock."""
    from pourcli.rig.sim import SimRig

    def fast(self, plan, task):
        return SimRig(task, seed=plan.seed, realtime=False, calibration=self.calibration)

    monkeypatch.setattr(KeyboardDemonstrator, "rig", fast)
