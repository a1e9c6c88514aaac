"""The dashboard under `App.run_test`, fed a fake record stream: keys, abort, result, replay, sizes."""

from __future__ import annotations

import math

from helpers import TARGET_ML, FakeSource, pour_records, wait_for, write_session
from textual.widgets import Static

from pourcli.stream import JobFinished
from pourcli.tui.app import PourDashboard, ReplayDashboard
from pourcli.tui.replay import STEP_TICKS, ReplaySource
from pourcli.tui.widgets.plot import TimePlot
from pourcli.tui.widgets.status import StatusPanel


async def test_ticks_reach_the_plots_and_the_status() -> None:
    app = PourDashboard(FakeSource(pour_records(), per_poll=100, finish=False))
    async with app.run_test(size=(120, 40)) as pilot:
        assert await wait_for(pilot, lambda: app.trace.n == 600)  # 7 polls
        assert app.context is not None and app.context.target == TARGET_ML
        poured = app.query_one("#poured", TimePlot)
        t_end, lo, hi = poured.limits()
        assert t_end >= 10.0 and hi >= TARGET_ML * 1.15 - 1e-9
        assert app.query_one("#angle", TimePlot).frames >= 1
        status = app.query_one(StatusPanel).plain
        assert "red-cup" in status and "100.0 mL" in status and "60.0 Hz" in status


async def test_q_refuses_while_pouring_and_space_aborts() -> None:
    source = FakeSource(pour_records(), per_poll=2)  # ~8 s of polls: still pouring when the keys come
    app = PourDashboard(source)
    async with app.run_test(size=(120, 40)) as pilot:
        assert await wait_for(pilot, lambda: app.trace.n > 0)  # pouring
        await pilot.press("q")
        await pilot.pause()
        assert app.is_running and app.finished is None  # still pouring: q only warns
        await pilot.press("space")
        await pilot.press("escape")  # a second abort key press asks nothing more
        assert source.aborts == 1 and app.aborting
        assert await wait_for(pilot, lambda: app.finished is not None)
        assert app.result is not None and app.result.status == "aborted"
        assert "aborted" in app.query_one(StatusPanel).plain  # the result stays on screen
        await pilot.press("q")
    assert app.return_value is not None and app.return_value.value == "outcome"


async def test_a_tiny_terminal_gets_a_message_not_a_crash() -> None:
    app = PourDashboard(FakeSource(pour_records(120)))
    async with app.run_test(size=(40, 10)) as pilot:
        assert await wait_for(pilot, lambda: app.screen.has_class("too-small"))
        assert "too small" in str(app.query_one("#too-small", Static).content)
        await pilot.resize_terminal(120, 40)
        assert await wait_for(pilot, lambda: not app.screen.has_class("too-small"))


async def test_replay_plays_steps_and_moves_between_trials() -> None:
    paths = write_session(n=2)
    now = [0.0]
    source = ReplaySource(paths, clock=lambda: now[0])
    app = ReplayDashboard(source)
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        await pilot.press("space")  # pause at the start
        assert not source.playing
        await pilot.press("right")
        await pilot.press("right")
        assert app.trace.n == 2 * STEP_TICKS
        await pilot.press("space")
        now[0] += 100.0  # much longer than the trial: it plays to the end
        assert await wait_for(pilot, lambda: source.at_end and app.result is not None)
        assert app.result.poured == 101.0
        await pilot.press("n")
        assert await wait_for(pilot, lambda: app.context is not None and "trial 2 of 2" in app.context.label)
        assert source.index == 1 and app.context is not None and "trial 2 of 2" in app.context.label
        assert app.result is None and app.trace.n == 0
        now[0] += 100.0
        assert await wait_for(pilot, lambda: app.result is not None)
        assert math.isclose(app.result.poured, 102.0)
        await pilot.press("q")
    assert not app.is_running


async def test_replay_steps_over_a_trial_that_went_bad_while_it_was_open() -> None:
    """`n` onto a trial overwritten or deleted since `pour view` started raised a traceback."""
    paths = write_session(n=3)
    source = ReplaySource(paths, clock=lambda: 0.0)
    paths[1].write_bytes(b"garbage")
    paths[2].unlink()
    app = ReplayDashboard(source)
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        await pilot.press("n")  # 2 is garbage, 3 is gone: round to 1 again
        assert await wait_for(pilot, lambda: source.index == 0 and app.context is not None)
        await pilot.press("p")
        assert source.index == 0 and app.is_running
        await pilot.press("q")
    assert not app.is_running


async def test_ctrl_c_aborts_like_space_and_the_command_ends_as_on_ctrl_c() -> None:
    from pourcli import interrupts

    source = FakeSource(pour_records(), per_poll=2)  # ~8 s of polls: still pouring when the keys come
    app = PourDashboard(source)
    interrupts.reset()
    try:
        async with app.run_test(size=(120, 40)) as pilot:
            assert await wait_for(pilot, lambda: app.trace.n > 0)  # pouring
            await pilot.press("ctrl+c")
            assert source.aborts == 1
            # once the pour is over, the dashboard closes: Ctrl-C ends the command
            assert await wait_for(pilot, lambda: not app.is_running)
        assert interrupts.exit_code() == 130  # (space aborts too, but the command then ends with 1)
    finally:
        interrupts.reset()


async def test_a_failed_job_is_shown_and_q_then_quits() -> None:
    records = [*pour_records(30), JobFinished(error="RigFault: the scale sent no reading")]
    app = PourDashboard(FakeSource(records, finish=False))
    async with app.run_test(size=(120, 40)) as pilot:
        assert await wait_for(pilot, lambda: "state failed" in app.query_one(StatusPanel).plain)
        plain = app.query_one(StatusPanel).plain
        assert "state failed" in plain and "the scale sent no reading" in plain
        await pilot.press("q")
    assert app.return_value is not None and app.return_value.error.startswith("RigFault")


async def test_without_colour_the_target_line_still_reads(monkeypatch) -> None:
    monkeypatch.setenv("NO_COLOR", "1")
    app = PourDashboard(FakeSource(pour_records()))
    async with app.run_test(size=(120, 40)) as pilot:
        poured = app.query_one("#poured", TimePlot)
        assert await wait_for(pilot, lambda: poured.frames >= 1)
        assert app.no_color
        assert poured.series[1].dash > 0 and poured.frames >= 1
