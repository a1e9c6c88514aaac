"""SVG snapshots of the dashboard's main screens, from fixed data (update: pytest --snapshot-update)."""

from __future__ import annotations

from helpers import FakeSource, pour_records, write_session

from pourcli.tui.app import PourDashboard, ReplayDashboard
from pourcli.tui.replay import ReplaySource


async def _settle(pilot) -> None:
    await pilot.pause(0.1)


def test_snapshot_pouring(snap_compare) -> None:
    app = PourDashboard(FakeSource(pour_records()[:301], finish=False))
    assert snap_compare(app, terminal_size=(160, 50), run_before=_settle)


def test_snapshot_result_stays_after_the_pour(snap_compare) -> None:
    app = PourDashboard(FakeSource(pour_records()))
    assert snap_compare(app, terminal_size=(120, 40), run_before=_settle)


def test_snapshot_replay_paused(snap_compare) -> None:
    paths = write_session(n=2)
    source = ReplaySource(paths, clock=lambda: 0.0)
    source.toggle()  # paused at the start; six steps draw 0.6 s of the pour
    assert snap_compare(ReplayDashboard(source), terminal_size=(120, 40), press=["right"] * 6,
                        run_before=_settle)


def test_snapshot_too_small(snap_compare) -> None:
    app = PourDashboard(FakeSource(pour_records()[:120], finish=False))
    assert snap_compare(app, terminal_size=(50, 12), run_before=_settle)
