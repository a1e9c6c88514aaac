"""The dashboard's parts without a screen: braille raster, plot scales, trace figures, replay, `pour view`."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import typer
from helpers import synthetic_trial, write_session

from pourcli import sessions
from pourcli.control import TickRecord
from pourcli.errors import BadInput
from pourcli.jobs import pour_job
from pourcli.live import start
from pourcli.pouring import PourResult
from pourcli.sessions import read_trial
from pourcli.stream import JobFinished, PourContext
from pourcli.tui.replay import ReplaySource
from pourcli.tui.trace import PourTrace
from pourcli.tui.widgets.braille import BLANK, BrailleCanvas
from pourcli.tui.widgets.plot import nice_step
from pourcli.workflow import PourJob, PourRequest, run_job


def test_braille_dots_land_in_the_right_cell_and_bit() -> None:
    c = BrailleCanvas(cols=3, rows=2)
    c.dots(np.array([0.0, 1.0, 5.0]), np.array([0.0, 3.0, 7.0]), series=1)
    assert c.bits[0, 0] == 0x01 | 0x80  # top left and bottom right dot of the first cell
    assert c.bits[1, 2] == 0x80 and c.owner[1, 2] == 1
    assert c.row_text(0)[0] == "\u2881" and c.row_text(0)[1:] == "  "
    c.dots(np.array([99.0, -1.0]), np.array([0.0, 0.0]), series=0)  # off the canvas: skipped
    assert c.bits.sum() == 0x01 + 0x80 + 0x80


def test_a_polyline_is_unbroken_and_a_dashed_one_has_gaps() -> None:
    solid, dashed = BrailleCanvas(20, 1), BrailleCanvas(20, 1)
    solid.polyline(np.array([0.0, 39.0]), np.array([1.0, 1.0]), series=0)
    dashed.polyline(np.array([0.0, 39.0]), np.array([1.0, 1.0]), series=0, dash=2)
    assert (solid.bits[0] == 0x02 | 0x10).all()  # every dot of the second dot row
    assert 0 < np.count_nonzero(dashed.bits[0]) < 20
    runs = solid.row_runs(0)
    assert runs == [("\u2812" * 20, 0)]
    assert BrailleCanvas(4, 1).row_runs(0) == [("    ", BLANK)]


def test_nan_breaks_a_line() -> None:
    c = BrailleCanvas(10, 1)
    c.polyline(np.array([0.0, 5.0, np.nan, 15.0, 19.0]), np.array([0.0, 0.0, 0.0, 0.0, 0.0]), series=0)
    assert c.bits[0, 4] == 0 and c.bits[0, 0] and c.bits[0, 9]


@pytest.mark.parametrize(("span", "n", "step"), [(10.0, 5, 2.0), (9.4, 10, 1.0), (120.0, 4, 50.0), (0.3, 3, 0.1)])
def test_nice_steps(span: float, n: int, step: float) -> None:
    assert math.isclose(nice_step(span, n), step)


def _tick(i: int, lateness: float = 0.0, angle: float = 0.0) -> TickRecord:
    return TickRecord(i, i / 60, "pour", angle, 10.0, 10.0, 5.0, 5.0, lateness)


def test_trace_counts_dropped_frames_and_measures_the_loop_rate() -> None:
    trace = PourTrace(grams_per_unit=2.0, capacity=4)
    for i in [0, 1, 2, 5, 6, 7, 8, 9]:
        trace.add(_tick(i, lateness=0.001 * (i == 9), angle=3.0 * i))
    assert trace.n == 8 and trace.dropped == 2
    assert trace.poured()[-1] == 5.0  # grams shown in mL
    assert np.allclose(trace.measured_omega(), 180.0)  # 3 deg per 1/60 s
    assert trace.max_lateness_s == 0.001
    assert math.isnan(PourTrace().max_lateness_s)
    # 7 tick intervals over (9/60 + 1 ms) s, but the ticks 3 and 4 were dropped: 7 records span 9 ticks.
    assert math.isclose(trace.loop_rate_hz(), 7 / (9 / 60 + 0.001))


def test_replay_of_a_real_trial_streams_every_tick_then_its_result(workspace) -> None:
    outcome = run_job(PourJob(PourRequest(40), seed=3, session="replay"))
    now = [0.0]
    source = ReplaySource([outcome.trial.path], clock=lambda: now[0])
    first = source.drain()
    assert isinstance(first[0], PourContext) and first[0].target == pytest.approx(40.0, abs=0.01)
    now[0] = 1000.0
    records = source.drain()
    ticks = [r for r in records if isinstance(r, TickRecord)]
    trial = read_trial(outcome.trial.path)
    assert len(ticks) == trial.n_ticks and ticks[-1].phase == "settle" and ticks[0].phase == "pour"
    result = records[-1]
    assert isinstance(result, PourResult) and result.poured == pytest.approx(outcome.summary["poured_ml"], abs=0.01)


def test_pour_job_in_a_child_streams_the_real_loop(workspace) -> None:
    live = start(pour_job, PourJob(PourRequest(40), seed=2, session="child"))
    records: list = []
    outcome = live.wait(records.append)
    live.close()
    kinds = [type(r) for r in records]
    assert kinds[0] is PourContext and kinds[-2:] == [PourResult, JobFinished]
    assert sum(k is TickRecord for k in kinds) == outcome.trial.n_ticks
    assert records[-2].poured == pytest.approx(outcome.summary["poured_ml"], abs=0.01)
    assert outcome.trial.path.exists()


def test_pour_job_with_bad_input_fails_before_anything_moves(workspace) -> None:
    live = start(pour_job, PourJob(PourRequest(5000), session="child"))
    with pytest.raises(BadInput, match="--target"):
        live.wait()
    live.close()
    assert not (workspace / "sessions" / "child").exists()


def _view_app() -> typer.Typer:
    from pourcli.cli import view

    app = typer.Typer()
    view.register(app)
    app.command()(print)  # a second command, so `view` is addressed by name as in `pour`
    return app


@pytest.mark.parametrize(("args", "message"), [(["view", "nope"], "no session"),
                                               (["view", "empty"], "has no trials"),
                                               (["view", "demo", "--speed", "0"], "--speed")])
def test_pour_view_rejects_bad_input_as_bad_input(args: list[str], message: str) -> None:
    write_session("demo", n=1)
    from pourcli.sessions import resolve_session

    resolve_session("empty", create=True)
    with pytest.raises(BadInput, match=message):
        _view_app()(args, standalone_mode=False)


def test_pour_view_takes_a_trial_file_or_a_session() -> None:
    from pourcli.cli.view import trial_paths

    paths = write_session("demo", n=2)
    assert trial_paths("demo") == paths
    assert trial_paths(str(paths[1])) == [paths[1]]


def test_replay_of_a_trial_without_ticks_still_shows_its_result(workspace) -> None:
    empty = np.zeros(0)
    trial = replace(synthetic_trial(1), status="fault", status_reason="the scale sent no reading", poured_g=math.nan,
                    t_s=empty, angle_deg=empty, weight_tick_g=empty, weight_g=empty, omega_model_deg_s=empty,
                    omega_cmd_deg_s=empty, weight_raw_g=empty, weight_raw_t_s=empty)
    path = sessions.write_trial(sessions.resolve_session("faults", create=True), trial)
    records = ReplaySource([path], clock=lambda: 0.0).drain()
    assert isinstance(records[-1], PourResult) and records[-1].status == "fault"
    assert math.isnan(records[-1].poured)
