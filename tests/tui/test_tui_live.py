"""`pourcli.live`: a job in a spawned child streams records, aborts, errors and Ctrl-C come back right."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pourcli.control import TickRecord
from pourcli.errors import BadInput
from pourcli.live import JobFailed, start
from pourcli.rig.base import WallClock
from pourcli.stream import JobFinished, PourContext


def ticking_job(n: int, *, on_tick, abort) -> dict:
    """Ticks at 200 Hz until `n` ticks or an abort; returns how it ended."""
    clock = WallClock()
    on_tick(PourContext("red-cup", "water", "mL", 1.0, 100.0, "test"))
    for i in range(n):
        if abort.is_set():
            return {"ticks": i, "aborted": True, "reason": abort.reason}
        clock.sleep_until(i * 0.005)
        on_tick(TickRecord(i, i / 60, "pour", float(i), 0.0, 0.0, 1.0, 1.0, 0.0))
    return {"ticks": n, "aborted": False}


def flooding_job(job: tuple, *, on_tick, abort) -> dict:
    """Puts `n` ticks as fast as it can, then sets `flooded`; returns how many the sender dropped."""
    n, flooded = job
    for i in range(n):
        on_tick(TickRecord(i, 0.0, "pour", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    flooded.set()
    return {"dropped": on_tick.dropped}


def bad_input_job(_: object, *, on_tick, abort) -> None:
    raise BadInput("--target 900 mL must be below the initial amount (470 mL)")


def broken_job(_: object, *, on_tick, abort) -> None:
    raise OSError("scale port vanished")


def test_records_stream_in_order_and_the_value_comes_back() -> None:
    live = start(ticking_job, 50)
    records = []
    value = live.wait(records.append)
    live.close()
    assert value == {"ticks": 50, "aborted": False}
    assert isinstance(records[0], PourContext) and isinstance(records[-1], JobFinished)
    assert [r.i for r in records if isinstance(r, TickRecord)] == list(range(50))


def test_abort_reaches_the_child_loop() -> None:
    live = start(ticking_job, 100_000)
    while not any(isinstance(r, TickRecord) for r in live.drain()):
        time.sleep(0.01)
    live.abort()
    value = live.wait()
    live.close()
    assert value["aborted"] and value["ticks"] < 100_000


@pytest.mark.parametrize(("sig", "reason"), [(signal.SIGINT, "interrupted (Ctrl-C)"),
                                             (signal.SIGHUP, "hung up (SIGHUP: the terminal closed)"),
                                             (signal.SIGTERM, "terminated (SIGTERM)")])
def test_a_stop_signal_in_the_child_is_an_abort_not_a_crash(sig, reason) -> None:
    """The terminal's Ctrl-C, or its SIGHUP when it closes, reaches the loop's process too."""
    live = start(ticking_job, 100_000)
    while not any(isinstance(r, TickRecord) for r in live.drain()):
        time.sleep(0.01)
    os.kill(live.pid, sig)
    value = live.wait()
    assert value["aborted"] and value["reason"] == reason
    live.close()


def stuck_job(_: object, *, on_tick, abort) -> None:
    """A driver call that never returns: the abort is never looked at."""
    on_tick(PourContext("red-cup", "water", "mL", 1.0, 100.0, "test"))
    time.sleep(60)


def test_closing_a_stuck_job_ends_its_process() -> None:
    """close() gives the child its time to come upright, then kills it: SIGTERM is only an abort there."""
    live = start(stuck_job, None)
    while not live.drain():
        time.sleep(0.01)
    started = time.monotonic()
    live.close(timeout_s=0.5)
    assert not live._process.is_alive() and live._process.exitcode == -signal.SIGKILL
    assert time.monotonic() - started < 5


def checking_job(seconds: float, *, on_tick, abort) -> dict:
    """Does nothing but look at the abort for `seconds` (a loop's tick does so every time)."""
    on_tick(PourContext("red-cup", "water", "mL", 1.0, 100.0, "test"))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        abort.is_set()
    return {"reason": abort.reason}


def test_a_signal_during_the_loops_own_abort_check_never_deadlocks_it() -> None:
    """The child's handler used to take the shared event's lock, which the loop holds in is_set()."""
    live = start(checking_job, 1.5)
    while not live.drain():
        time.sleep(0.01)
    for _ in range(300):  # signals land all through is_set()
        os.kill(live.pid, signal.SIGHUP)
        time.sleep(0.002)
    deadline = time.monotonic() + 10
    while live.running and time.monotonic() < deadline:
        live.drain()
        time.sleep(0.01)
    assert not live.running and live.value()["reason"] == "hung up (SIGHUP: the terminal closed)"
    live.close()


def test_an_abort_carries_its_reason_into_the_trial(workspace) -> None:
    """The dashboard aborting for a SIGTERM records that, not "aborted by the operator"."""
    from pourcli.jobs import pour_job
    from pourcli.rig.factory import RigSettings
    from pourcli.sessions import read_trial
    from pourcli.workflow import PourJob, PourRequest

    job = PourJob(PourRequest(150.0, "red-cup", "water", 400.0), policy="switch-slow", seed=2,
                  rig=RigSettings(realtime=True))
    live = start(pour_job, job)
    while not any(isinstance(r, TickRecord) and r.angle_deg > 5 for r in live.drain()):
        time.sleep(0.01)
    live.abort("terminated (SIGTERM)")
    outcome = live.wait()
    live.close()
    trial = read_trial(outcome.summary["trial"])
    assert (trial.status, trial.status_reason) == ("aborted", "terminated (SIGTERM)")
    assert trial.angle_deg[-1] <= 1.0


def test_a_full_queue_drops_records_and_never_blocks_the_producer() -> None:
    """Nobody reads until the producer has made all its puts: a put that waited for a reader would
    never return, so the flood finishing at all is the proof, whatever the machine's load."""
    flooded = mp.get_context("spawn").Event()
    live = start(flooding_job, (20_000, flooded), queue_size=16)
    assert flooded.wait(timeout=120), "the producer blocked on a full queue"
    records: list = []
    value = live.wait(records.append)
    live.close()
    ticks = [r.i for r in records if isinstance(r, TickRecord)]
    assert ticks == list(range(16)) and isinstance(records[-1], JobFinished)  # the queue's 16, then the end
    assert value == {"dropped": 20_000 - 16}


def test_bad_input_and_failures_come_back_as_their_own_errors() -> None:
    live = start(bad_input_job, None)
    with pytest.raises(BadInput, match="must be below"):
        live.wait()
    live.close()
    live = start(broken_job, None)
    with pytest.raises(JobFailed, match="OSError: scale port vanished"):
        live.wait()
    live.close()


def test_the_resource_tracker_outlives_the_sighup_of_a_closed_terminal() -> None:
    """It reaches the whole process group; the tracker died of it, and the queues' cleanup raised."""
    script = textwrap.dedent("""
        import os, signal, sys, time
        from multiprocessing import resource_tracker
        sys.path.insert(0, sys.argv[1])
        from test_tui_live import ticking_job
        from pourcli.live import start
        live = start(ticking_job, 20)
        tracker = resource_tracker._resource_tracker._pid
        os.kill(tracker, signal.SIGHUP)
        live.wait()
        live.close()
        time.sleep(0.2)
        os.kill(tracker, 0)  # (raises if it died)
        print("tracker alive")
    """)
    done = subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "tracker alive" in done.stdout, done.stderr[-800:]
    assert "Traceback" not in done.stderr


def test_a_stop_signal_ends_a_dashboard_whose_screen_is_stuck() -> None:
    """A terminal gone without a SIGHUP blocks the screen for good: SIGTERM never ended the command."""
    script = textwrap.dedent("""
        import os, signal, sys, threading, time
        sys.path.insert(0, sys.argv[1])
        from test_tui_live import ticking_job
        from pourcli import interrupts
        from pourcli.tui import app as tui_app
        tui_app.STUCK_S = 0.5

        class StuckScreen:  # drawing on a terminal that is gone
            def __init__(self, live):
                pass

            def run(self):
                threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM)).start()
                while True:
                    time.sleep(0.05)

        with interrupts.installed():
            tui_app.run_with_dashboard(10_000_000, ticking_job, dashboard=StuckScreen)
    """)
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 143, done.stderr[-800:]
    assert time.monotonic() - started < 20
