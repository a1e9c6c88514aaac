"""The live pour dashboard: angle, velocity and poured amount against the target, plus status.

The app only reads a record source (`drain()` without waiting, `abort()`): a `live.LiveJob`
running the loop in a child process, a `ReplaySource` of recorded trials, or a fixed list in
tests. A timer drains the source and redraws at 30 Hz; nothing here ever paces the loop.
A job of many pours (practice, GSSP, demos) sends a `PourContext` per pour (the plots start
over), `JobStatus` lines between pours and `Prompt`s when it waits for the operator; the
`RecordDashboard` forwards the demonstrator's keys to the job (`send_key`).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Sequence
from contextlib import suppress
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar, NoReturn, Protocol

import numpy as np
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.events import Resize
from textual.widgets import Footer, Static

from pourcli import interrupts
from pourcli.control import TickRecord
from pourcli.jobs import pour_job
from pourcli.live import JobFunction, LiveJob, start
from pourcli.pouring import PourResult
from pourcli.stream import JobFinished, JobStatus, LiveRecord, PourContext, Prompt
from pourcli.tui.replay import ReplaySource
from pourcli.tui.trace import PourTrace
from pourcli.tui.widgets.plot import Series, TimePlot
from pourcli.tui.widgets.status import StatusPanel
from pourcli.workflow import PourJob, build_task

FPS = 40.0  # polls per second; ~35 redraws/s reached in a 160x50 tmux (bench/bench_tui.py)
STATUS_HZ = 5.0  # the panel's figures change slowly; each update re-lays out the screen (~10 ms)
MIN_SIZE = (60, 18)  # below this the plots are unreadable: a message instead
HANG_UP_WAIT_S = 60.0  # after a hang-up, for the job to bring the container upright and write its trial
STUCK_S = 10.0  # after the job ended on a stop signal, for the screen to close before the process ends itself
UI_NICENESS = 5  # the screen yields the CPU to the loop's process when both want it


def yield_cpu_to_loop() -> None:
    """Lower this (the screen's) process priority, after the loop's process was started.

    On a busy machine the drawing then waits, not the loop. Lowering needs no privilege;
    the loop process keeps its own priority (it was spawned before).
    """
    with suppress(OSError):
        os.nice(UI_NICENESS)


class RecordSource(Protocol):
    def drain(self) -> list[LiveRecord]: ...

    def abort(self, reason: str = "") -> None: ...


class PourDashboard(App[JobFinished | None]):
    """Shows the records of one job (live) or of recorded trials (replay)."""

    CSS_PATH = Path(__file__).with_name("dashboard.tcss")  # absolute: subclasses live elsewhere
    TITLE = "pour"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("space", "abort", "Abort pour"),
        Binding("escape", "abort", "Abort", show=False),
        Binding("ctrl+c", "interrupt", "Abort", show=False, priority=True),
        Binding("q", "quit_when_idle", "Quit"),
    ]

    def __init__(self, source: RecordSource, *, fps: float = FPS) -> None:
        super().__init__()
        self.source = source
        self.replay = isinstance(source, ReplaySource)
        self.fps = fps
        self.context: PourContext | None = None
        self.trace = PourTrace()
        self.result: PourResult | None = None
        self.finished: JobFinished | None = None
        self.aborting = False
        self.label: str | None = None  # what the job is doing between pours (JobStatus), over the context's
        self.prompt: Prompt | None = None  # the job waits for the operator
        self._status_due = 0.0

    def compose(self) -> ComposeResult:
        with Horizontal(id="body"):
            with Vertical(id="plots"):
                yield TimePlot("angle θ (deg)", [Series("angle", "dodger_blue1")], y_span=(0.0, 90.0), id="angle")
                yield TimePlot("velocity ω (deg/s)", [Series("commanded", "orange1"), Series("measured", "green3")],
                               y_span=(-30.0, 30.0), id="velocity")
                yield TimePlot("poured", [Series("poured", "deep_sky_blue1"), Series("target", "red1", dash=2)],
                               y_span=(0.0, 10.0), id="poured")
            yield StatusPanel(id="status")
        yield Static("", id="too-small")
        yield Static("", id="prompt")
        yield Footer()

    def on_mount(self) -> None:
        self._check_size(self.size.width, self.size.height)
        self.poll()
        self.set_interval(1.0 / self.fps, self.poll)

    def on_resize(self, event: Resize) -> None:
        self._check_size(event.size.width, event.size.height)

    def _check_size(self, width: int, height: int) -> None:
        small = width < MIN_SIZE[0] or height < MIN_SIZE[1]
        self.screen.set_class(small, "too-small")
        if small:
            keys = "space/Esc aborts the pour, q quits" if not self.replay else "q quits"
            self.query_one("#too-small", Static).update(
                f"terminal too small ({width}x{height}): the dashboard needs {MIN_SIZE[0]}x{MIN_SIZE[1]}\n"
                f"{self.state} — {keys}")

    @property
    def state(self) -> str:
        if self.replay:
            src = self.source
            assert isinstance(src, ReplaySource)
            return "replay: playing" if src.playing else ("replay: end" if src.at_end else "replay: paused")
        if self.finished is not None:
            return "failed" if self.finished.error else "done"
        if self.aborting:
            return "aborting: returning upright"
        if self.prompt is not None:
            return "waiting for you"
        if self.label is not None:
            return "working"
        return "pouring" if self.context is not None else "starting"

    # -- the stream ---------------------------------------------------------------------
    def poll(self) -> None:
        """Drain the source, update the trace, redraw what changed; act on a signal (`run_with_dashboard`)."""
        if interrupts.received():
            self._on_signal()
        records = self.source.drain()
        if not records:
            return
        for rec in records:
            self.handle(rec)
        now = time.monotonic()
        due = now >= self._status_due or not all(isinstance(r, TickRecord) for r in records)
        if due:
            self._status_due = now + 1.0 / STATUS_HZ
        self.redraw(status=due)

    def handle(self, rec: LiveRecord) -> None:
        if isinstance(rec, TickRecord):
            self.trace.add(rec)
        elif isinstance(rec, PourContext):
            self.context, self.result, self.label = rec, None, None
            self.trace = PourTrace(rec.density_g_per_ml)
            self.show_prompt(None)
        elif isinstance(rec, PourResult):
            self.result = rec
        elif isinstance(rec, JobStatus):
            self.label = rec.text
        elif isinstance(rec, Prompt):
            self.show_prompt(rec)
        elif isinstance(rec, JobFinished):
            self.finished = rec
            self.show_prompt(None)

    def show_prompt(self, prompt: Prompt | None) -> None:
        self.prompt = prompt
        widget = self.query_one("#prompt", Static)
        widget.display = prompt is not None
        if prompt is not None:
            widget.update("\n".join([*prompt.lines, prompt.choices]))

    def redraw(self, *, status: bool = True) -> None:
        tr = self.trace
        t = tr.t_s
        self.query_one("#angle", TimePlot).set_data(t, [tr.column("angle_deg")])
        self.query_one("#velocity", TimePlot).set_data(t, [tr.column("omega_cmd_deg_s"), tr.measured_omega()])
        poured = self.query_one("#poured", TimePlot)
        target = self.context.target if self.context is not None else math.nan
        unit = self.context.unit if self.context is not None else ""
        poured.title = f"poured ({unit})" if unit else "poured"
        poured.y_span = (0.0, max(10.0, 1.15 * target)) if math.isfinite(target) else (0.0, 10.0)
        t_target = t if tr.n else np.array([0.0, poured.t_span_s])  # the target line shows before any tick
        poured.set_data(t_target, [tr.poured(), np.full(len(t_target), target)])
        if status or self.result is not None or self.finished is not None:
            self.update_status()

    def update_status(self) -> None:
        self.query_one(StatusPanel).show(self.context, self.trace, self.result, self.state,
                                         self.finished.error if self.finished else "", self.label)
        self._check_size(self.size.width, self.size.height)

    # -- keys ---------------------------------------------------------------------------
    def action_abort(self) -> None:
        if self.finished is not None or self.aborting or self.replay:
            return
        self.aborting = True
        signalled = interrupts.received()  # the trial says why: the operator's abort, or that signal
        self.source.abort(interrupts.MESSAGES[signalled] if signalled else "")
        self.notify("abort requested: the container is turned back upright first")
        self.redraw()

    def _on_signal(self) -> None:
        """A SIGINT, SIGTERM or SIGHUP from outside: abort as Ctrl-C does, and close once the work is safe
        (nobody may be at the keyboard to press q)."""
        if self.replay or self.finished is not None:
            self.exit(self.finished)
        elif not self.aborting:
            self.action_abort()

    def action_interrupt(self) -> None:
        """Ctrl-C: as on the command line, and as a SIGINT from outside, the command ends with exit
        code 130 once the work in progress is safe (a pour brought back upright first, as with space)."""
        interrupts.note("SIGINT")
        self._on_signal()

    def action_quit_when_idle(self) -> None:
        if self.replay or self.finished is not None:
            self.exit(self.finished)
        else:
            self.notify("a pour is running: press space or Esc to abort it first", severity="warning")

    def _replay(self) -> ReplaySource:
        assert isinstance(self.source, ReplaySource)
        return self.source

    def action_toggle_play(self) -> None:
        self._replay().toggle()
        self.poll()
        self.update_status()

    def action_step(self) -> None:
        self._replay().step()
        self.poll()
        self.update_status()

    def action_next_trial(self, delta: int = 1) -> None:
        if note := self._replay().next_trial(delta):
            self.notify(note, severity="warning")
        self.poll()

    def action_previous_trial(self) -> None:
        self.action_next_trial(-1)


class ReplayDashboard(PourDashboard):
    """The dashboard over recorded trials: `pour view`."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("space", "toggle_play", "Play/pause"),
        Binding("right,full_stop", "step", "Step"),
        Binding("n", "next_trial", "Next trial"),
        Binding("p", "previous_trial", "Previous"),
        Binding("q", "quit_when_idle", "Quit"),
        Binding("escape", "quit_when_idle", "Quit", show=False),
        Binding("ctrl+c", "interrupt", "Quit", show=False, priority=True),
    ]


class RecordDashboard(PourDashboard):
    """`pour record --demonstrator keyboard`: the demonstrator's keys go to the job in the child.

    The tilt keys are `KeyboardHuman`'s; between demos the same channel answers the job's
    prompts (enter start/keep, s skip, r redo, q stop). Esc aborts the demo in progress.
    """

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("right,d", "send_key('right')", "Faster"),
        Binding("left,a", "send_key('left')", "Slower/back"),
        Binding("space", "send_key('space')", "Hold"),
        Binding("enter,b", "send_key('enter')", "Upright · start · keep"),
        Binding("s", "send_key('s')", "Skip"),
        Binding("r", "send_key('r')", "Redo"),
        Binding("q", "send_key('q')", "Stop · quit"),
        Binding("escape", "abort", "Abort"),
        Binding("ctrl+c", "interrupt", "Abort", show=False, priority=True),
    ]

    def action_send_key(self, name: str) -> None:
        if self.finished is not None:
            if name == "q":
                self.exit(self.finished)
            return
        self.source.send_key(name)  # type: ignore[attr-defined]  # a LiveJob started with keys=True


def run_with_dashboard(job: Any, fn: JobFunction = pour_job, *, dashboard: type[PourDashboard] = PourDashboard,
                       keys: bool = False) -> Any:
    """Run `fn(job)` (a pour by default) in a child process while `dashboard` shows it.

    Returns the job's value (`PourOutcome` for a pour); raises BadInput or JobFailed as the job
    did. Closing the dashboard early aborts the pour and waits until the container is upright.
    `keys` opens the key channel (the `RecordDashboard` forwards the operator's keys on it).
    """
    if isinstance(job, PourJob):
        build_task(job.request)  # bad input is a one-line error before the screen opens
        job = replace(job, rig=replace(job.rig, realtime=True))  # the simulated rig runs in real time while watched
    live = start(fn, job, quiet=True, keys=keys)
    yield_cpu_to_loop()
    try:
        # The dashboard polls for the signals (PourDashboard.poll); a hang-up cannot wait for that.
        watch = _StuckScreenWatch(live)
        with interrupts.deferred(on_hangup=lambda: _hung_up(live), on_stop=watch.arm):
            try:
                dashboard(live).run()
            finally:
                watch.closed.set()
        if live.running:  # quit with ctrl+q mid-pour: abort, bring upright, keep the trial
            live.abort()
            live.wait()
    finally:
        live.close()
    return live.value()


def _hung_up(live: LiveJob | None = None) -> NoReturn:
    """SIGHUP: the terminal closed, and Textual blocks for good drawing on it (its writer thread
    dies and the queue to it fills), so the screen is never closed. The job's process brings the
    container upright and writes the trial (it was told why); then this process ends at once."""
    if live is not None:
        live.abort(interrupts.MESSAGES["SIGHUP"])
        live.close(timeout_s=HANG_UP_WAIT_S)
    os._exit(interrupts.EXIT_CODES["SIGHUP"])


class _StuckScreenWatch:
    """SIGINT or SIGTERM: the dashboard aborts the pour and closes once it is safe (`poll`). A terminal
    that went away without a SIGHUP blocks the screen for good, though, and the signal would never
    end the command: this watch aborts the job itself, waits for its process to end (killing it after
    HANG_UP_WAIT_S, the time to come upright), and ends this process if the dashboard has still not
    closed STUCK_S later."""

    def __init__(self, live: LiveJob) -> None:
        self.live = live
        self.closed = threading.Event()  # the dashboard returned: nothing is stuck
        self._thread: threading.Thread | None = None

    def arm(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="pour-stop-watch", daemon=True)
            self._thread.start()

    def _watch(self) -> None:
        self.live.abort(interrupts.MESSAGES[interrupts.received() or "SIGTERM"])
        ended = self.live.wait_for_process(HANG_UP_WAIT_S)
        if self.closed.is_set():  # the dashboard closed: the command ends its own way
            return
        if not ended:
            self.live.kill()
        if not self.closed.wait(STUCK_S):
            os._exit(interrupts.exit_code() or 1)


def replay(paths: Sequence[Path], *, speed: float = 1.0) -> None:
    """Replay recorded trials in the dashboard (`pour view`)."""
    with interrupts.deferred(on_hangup=_hung_up):
        ReplayDashboard(ReplaySource(paths, speed=speed)).run()
