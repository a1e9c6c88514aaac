"""Issue 11.10: one interrupt rule for every command.

Ctrl-C ends with exit code 130, SIGTERM with 143 and SIGHUP with 129, the work done so far is kept and said in one
line, and with --json the document of what was done says "status": "interrupted". The signals are
real (sent to this process while `pour` runs in it, or to a `pour` child process).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest

from pourcli import sessions
from pourcli.cli import run as run_cli
from pourcli.cli import train as train_cli

# SIGHUP: the terminal or the SSH session closed (it used to kill `pour` mid-pour, the container tilted)
SIGNALS = [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM"), (signal.SIGHUP, 129, "SIGHUP")]


@pytest.fixture()
def signal_at_tick(monkeypatch):
    """`pour run` in this process gets `sig` at its 180th tick (mid-pour), as from a terminal or a supervisor."""
    def arm(sig: int) -> None:
        real = run_cli.run_job

        def run_job(job, *, on_tick=None, **kwargs):
            def tick(rec):
                if rec.i == 180 and rec.phase == "pour":
                    os.kill(os.getpid(), sig)
                if on_tick is not None:
                    on_tick(rec)

            return real(job, on_tick=tick, **kwargs)

        monkeypatch.setattr(run_cli, "run_job", run_job)

    return arm


def signal_in_pour(monkeypatch, sig: int, pour: int, tick: int) -> None:
    """This process gets `sig` at tick `tick` of its `pour`-th pour (1-based; pours run one by one here)."""
    from pourcli import control

    real = control._Loop._tick
    loops = []

    def ticked(self, phase, choose):
        if self.i == 0:
            loops.append(self)
        if len(loops) == pour and self.i == tick and phase == "pour":
            os.kill(os.getpid(), sig)
        real(self, phase, choose)

    monkeypatch.setattr(control._Loop, "_tick", ticked)


@pytest.mark.parametrize(("sig", "code", "words"), SIGNALS)
def test_run_interrupted_mid_pour_ends_upright_with_the_trial_and_the_signals_code(
        pour_cli, signal_at_tick, sig, code, words):
    signal_at_tick(sig)
    got, out, err = pour_cli("run", "--target", "150", "--policy", "switch-slow", "--seed", "3", "--json")
    assert got == code, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and words in doc["status_reason"]
    trial = sessions.read_trial(doc["trial"])
    assert trial.status == "aborted" and words in trial.status_reason
    assert trial.angle_deg.max() > 8 and trial.angle_deg[-1] <= 1.0  # it was pouring, it is upright
    assert "Traceback" not in err


@contextmanager
def signal_at_epoch(monkeypatch, sig: int, epoch: int):
    @contextmanager
    def progress(description, epochs, console=None):
        def on_epoch(report):
            if report.epoch == epoch:
                os.kill(os.getpid(), sig)

        yield on_epoch

    monkeypatch.setattr(train_cli, "epoch_progress", progress)
    yield


@pytest.mark.parametrize(("sig", "code", "words"), SIGNALS)
def test_train_interrupted_keeps_the_best_model_and_exits_with_the_signals_code(
        pour_cli, workspace, monkeypatch, sig, code, words):
    from test_cli_errors import demo_trial

    folder = workspace / "sessions" / "demos"
    rng = np.random.default_rng(0)
    for _ in range(4):
        sessions.write_trial(folder, demo_trial(rng))
    with signal_at_epoch(monkeypatch, sig, epoch=3):
        got, out, err = pour_cli("train", "demos", "--epochs", "500", "--out", "T1", "--json")
    assert got == code, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and doc["interrupted"] is True and doc["model"] == "T1"
    assert (workspace / "models" / "T1" / "weights.pt").is_file()  # SIGTERM used to save nothing
    last = err.strip().splitlines()[-1]
    assert words in last and "): training stopped after epoch" in last and last.endswith("T1 keeps the model so far")
    code, out, err = pour_cli("models", "--json")
    listed = {m["id"]: m for m in json.loads(out)["models"]}["T1"]
    assert listed["interrupted"] is True and listed["epochs_run"] < listed["epochs"] == 500


def test_gssp_interrupted_prints_json_and_stays_resumable(pour_cli, workspace, monkeypatch):
    """`gssp --json` used to print nothing on Ctrl-C."""
    from pourcli.cli import gssp as gssp_cli

    def pour_done(self, record, done, total):
        if done == 1:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(gssp_cli._Progress, "pour_done", pour_done)
    got, out, err = pour_cli("gssp", "--mode", "batch", "--container", "red-cup", "--n", "3", "--epochs", "2",
                             "--eval-pours", "0", "--session", "g1", "--json")
    assert got == 130, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and doc["resume"] == "pour gssp --resume g1"
    assert "continue with: pour gssp --resume g1" in err.strip().splitlines()[-1]
    assert len(sessions.list_trials(workspace / "sessions" / "g1")) >= 1  # the finished practice is kept


def pour_process(home: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "POUR_HOME": str(home), "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen([sys.executable, "-m", "pourcli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_pour_process_signalled_mid_pour_exits_with_the_signals_code(workspace, sig, code):
    """The console entry point itself, signalled from outside as a terminal or a supervisor would."""
    proc = pour_process(workspace, "run", "--target", "250", "--policy", "switch-slow", "--seed", "4",
                        "--realtime", "--json")
    deadline = time.monotonic() + 60
    while not (workspace / "sessions" / "runs").is_dir() and time.monotonic() < deadline:
        time.sleep(0.05)  # the session is resolved (handlers installed) just before the rig is built
    time.sleep(6.0)  # the rig is built and the 13 s pour under way (a signal before the pour moves nothing)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted"
    trial = sessions.read_trial(doc["trial"])
    assert trial.status == "aborted" and trial.angle_deg[-1] <= 1.0
    assert "Traceback" not in err


SIGKILL_WRITER = """
import sys
import numpy as np
from pourcli import sessions
from test_sessions import make_trial
session = sessions.Path(sys.argv[1])
while True:
    sessions.write_trial(session, make_trial("eval", n=20000))
    print("written", flush=True)
"""


def test_sigkill_during_trial_writes_never_leaves_a_damaged_trial(tmp_path):
    """SIGKILL cannot be caught: the trial being written is lost, every trial already written is whole."""
    session = tmp_path / "s"
    session.mkdir()
    tests_dir = str(Path(__file__).parent.parent / "core")  # where test_sessions.make_trial lives
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests_dir, *sys.path])}
    written = 0
    for delay in (0.8, 1.1, 1.5):
        proc = subprocess.Popen([sys.executable, "-c", SIGKILL_WRITER, str(session)], env=env,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline() == "written\n"  # at least one whole trial, then kill mid-write
        time.sleep(delay)
        proc.kill()
        rest = proc.communicate()[0]
        written += 1 + rest.count("written")
        finished = sessions.list_trials(session)
        assert len(finished) >= written  # nothing that was reported written is gone
        for path in finished:
            assert sessions.read_trial(path).n_ticks == 20000
    leftovers = [p.name for p in session.iterdir() if not sessions._TRIAL_NAME.match(p.name)]
    assert all(name.startswith(".tmp-") for name in leftovers)  # hidden, ignored by every reader


def test_eval_interrupted_stops_after_the_pour_and_keeps_its_trials(pour_cli, workspace, monkeypatch):
    """Ctrl-C in `pour eval` used to abort one pour and go on with the next ones."""
    signal_in_pour(monkeypatch, signal.SIGINT, pour=1, tick=120)
    got, out, err = pour_cli("eval", "--pours", "4", "--policy", "switch-slow", "--session", "e1", "--json")
    assert got == 130, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and doc["pours_done"] == 0  # the stopped pour is kept, not counted
    (trial,) = sessions.session_trials(workspace / "sessions" / "e1")
    assert trial.status == "aborted" and trial.angle_deg[-1] <= 1.0


def test_eval_interrupted_reports_the_errors_of_the_pours_it_finished(pour_cli, workspace, monkeypatch):
    """The document of an interrupted evaluation had the count of its pours but none of their errors."""
    signal_in_pour(monkeypatch, signal.SIGTERM, pour=3, tick=60)
    got, out, err = pour_cli("eval", "--pours", "5", "--policy", "pid", "--session", "e2", "--json")
    assert got == 143, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and doc["pours_done"] == 2
    (row,) = doc["results"]
    assert row["policy"] == "pid" and row["n"] == 2 and row["mu_e"] is not None
    signal_in_pour(monkeypatch, signal.SIGTERM, pour=3, tick=60)
    got, out, err = pour_cli("eval", "--pours", "5", "--policy", "pid", "--session", "e3")
    assert got == 143 and "stopped after 2 of 5 pours" in err
    assert "pid" in out and "μe" in out  # the table of what was measured


def test_record_interrupted_keeps_the_demos_and_exits_with_the_signals_code(pour_cli, workspace, monkeypatch):
    """`pour record` used to end with exit code 1 on Ctrl-C."""
    signal_in_pour(monkeypatch, signal.SIGTERM, pour=2, tick=90)
    got, out, err = pour_cli("record", "--n", "4", "--seed", "1", "--session", "d1", "--json")
    assert got == 143, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and "SIGTERM" in doc["stopped"]
    first, second = sessions.session_trials(workspace / "sessions" / "d1")
    assert first.status == "ok" and second.status == "aborted" and second.angle_deg[-1] <= 1.0


@pytest.mark.parametrize(("sig", "code", "words"), SIGNALS)
def test_record_interrupted_between_demos_still_says_what_it_kept(pour_cli, workspace, monkeypatch, sig, code,
                                                                   words):
    """A signal between two demos gave no count, and `--json` no document of what was kept."""
    from pourcli.record import loop

    real, calls = loop.record_one, []

    def record_one(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), sig)  # lands after the second demo, before the third pours
        return real(*args, **kwargs)

    monkeypatch.setattr(loop, "record_one", record_one)
    got, out, err = pour_cli("record", "--n", "5", "--seed", "1", "--session", "d2", "--json")
    assert got == code, err
    doc = json.loads(out)
    assert doc["n_recorded"] == 2 and words in doc["stopped"] and doc["status"] == "interrupted"
    assert [t.status for t in sessions.session_trials(workspace / "sessions" / "d2")] == ["ok", "ok"]
    calls.clear()
    got, out, err = pour_cli("record", "--n", "5", "--seed", "1", "--session", "d3")
    assert got == code and "2 demos in" in out and "stopped early" in out, err


def _drop_with_a_callback_raising(exc: BaseException) -> None:
    """Let a weakref callback raise `exc`: Python cannot propagate it and hands it to sys.unraisablehook."""
    import weakref

    class Thing:
        pass

    def callback(_ref) -> None:
        raise exc

    thing = Thing()
    ref = weakref.ref(thing, callback)
    del thing
    assert ref() is None


def test_a_signal_landing_in_a_callback_prints_no_traceback(monkeypatch):
    """A Ctrl-C that lands while a weakref callback runs (seen as the work finished) is noted, not printed."""
    from pourcli import interrupts

    reported: list[type] = []  # what reaches the hook that prints "Exception ignored in ..." and a traceback
    monkeypatch.setattr(sys, "unraisablehook", lambda info: reported.append(type(info.exc_value)))
    with interrupts.installed():
        _drop_with_a_callback_raising(KeyboardInterrupt())
        _drop_with_a_callback_raising(ValueError("a real bug in a callback"))
    assert reported == [ValueError]  # anything but an interrupt is still reported
    _drop_with_a_callback_raising(KeyboardInterrupt())  # outside a command, Python's rule again
    assert reported == [ValueError, KeyboardInterrupt]


@pytest.mark.parametrize("lost", [KeyboardInterrupt(), "SIGTERM", "SIGHUP"])
def test_a_signal_lost_in_a_callback_still_stops_the_work(monkeypatch, lost):
    """Python drops an interrupt raised in a weakref callback: a list of 600 pours poured on to its
    end after a SIGTERM (1 time in 5). It is delivered again, and raises in the work."""
    from pourcli import interrupts

    exc = lost if isinstance(lost, BaseException) else interrupts.Terminated(lost)
    with pytest.raises(KeyboardInterrupt) as stopped, interrupts.installed():
        _drop_with_a_callback_raising(exc)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # the work, going on
            time.sleep(0.001)
    assert type(stopped.value) is type(exc) and str(stopped.value) == str(exc)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_a_signal_lost_in_a_callback_during_a_pour_still_stops_the_pour(name):
    """During a pour SIGTERM and SIGHUP raise the loop's own PourInterrupted: that one was not sent again."""
    from pourcli import control, interrupts

    lost = control.PourInterrupted(interrupts.MESSAGES[name], signal_name=name)
    with pytest.raises(control.PourInterrupted) as stopped, interrupts.installed(), control._sigterm_interrupts():
        _drop_with_a_callback_raising(lost)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # the pour, going on
            time.sleep(0.001)
    assert stopped.value is not lost and stopped.value.signal_name == name


def test_an_abort_request_lost_in_a_callback_is_no_signal_to_send(monkeypatch):
    from pourcli import control, interrupts

    reported = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: reported.append(type(info.exc_value)))
    with interrupts.installed():
        _drop_with_a_callback_raising(control.PourInterrupted("aborted by the operator"))
        time.sleep(0.1)  # (a redelivered signal would raise here)
    assert reported == [control.PourInterrupted]


def test_a_document_printed_after_a_signal_carries_its_exit_code_and_message(capsys):
    from pourcli import interrupts
    from pourcli.cli import output

    with interrupts.installed():
        interrupts.note("SIGTERM")
        output.print_json({"done": True})
    doc = json.loads(capsys.readouterr().out)
    assert doc == {"message": "terminated (SIGTERM)", "done": True, "status": "interrupted", "signal": "SIGTERM",
                   "exit_code": 143}


def test_practice_interrupted_says_what_it_practised_as_a_finished_run_does(pour_cli, workspace, monkeypatch):
    from pourcli import control

    real = control._Loop._tick
    ticks = [0]

    def tick(self, phase, choose):
        ticks[0] += 1
        if ticks[0] == 900:  # in the second or third practice (they pour one by one in this process)
            os.kill(os.getpid(), signal.SIGTERM)
        real(self, phase, choose)

    monkeypatch.setattr(control._Loop, "_tick", tick)
    monkeypatch.setattr("pourcli.pour_pool.can_pool", lambda *a, **k: False)
    got, out, err = pour_cli("practice", "--n", "5", "--seed", "2", "--session", "p1", "--json")
    assert got == 143, err
    doc = json.loads(out)
    assert doc["status"] == "interrupted" and doc["exit_code"] == 143
    assert {"model", "container", "material", "seed", "plan", "mu_e", "sigma_e", "n_timed_out"} <= set(doc)
    assert doc["n"] == len(doc["practices"]) >= 1 and doc["model"] == "M0" and doc["container"] == "red-cup"


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_a_terminal_that_closes_mid_pour_leaves_the_container_upright_and_pour_exits(workspace):
    """The dashboard on a pty; the pty closes (the terminal or SSH session went): SIGHUP.

    Before, SIGHUP killed `pour` at once (nothing written, the container tilted); with the screen
    gone Textual then blocked for good writing to it, so the process never ended."""
    import fcntl
    import termios
    import threading

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, b"\x28\x00\x78\x00\x00\x00\x00\x00")  # 40 rows, 120 columns

    def controlling_terminal() -> None:
        os.setsid()
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    env = {**os.environ, "POUR_HOME": str(workspace), "PYTHONPATH": os.pathsep.join(sys.path), "TERM": "xterm"}
    proc = subprocess.Popen([sys.executable, "-m", "pourcli", "run", "--target", "300", "--policy", "switch-slow",
                             "--seed", "4", "--session", "h"], env=env, stdin=slave, stdout=slave, stderr=slave,
                            preexec_fn=controlling_terminal)
    os.close(slave)
    screen = []

    def drain() -> None:
        with suppress(OSError):
            while chunk := os.read(master, 65536):
                screen.append(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    deadline = time.monotonic() + 60
    while b"pouring" not in b"".join(screen) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(3.0)  # the pour under way, tilted
    os.close(master)  # the terminal is gone
    assert proc.wait(timeout=90) == 129
    (path,) = sessions.list_trials(workspace / "sessions" / "h")
    trial = sessions.read_trial(path)
    assert (trial.status, trial.status_reason) == ("aborted", "hung up (SIGHUP: the terminal closed)")
    assert trial.angle_deg.max() > 8 and trial.angle_deg[-1] <= 1.0
