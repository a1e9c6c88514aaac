"""Does the dashboard disturb the 60 Hz loop? And how fast do its plots redraw at 160x50?

Runs the real pour (simulated rig in real time, `jobs.pour_job` in a child process) several
times per case, interleaved, and prints the loop's period jitter |period - 16.67 ms| (p50, p99,
max over every tick, measured in the child from when each tick really started):

- floor:   a bare 60 Hz `WallClock.sleep_until` loop in a child process (the machine's own noise)
- off:     the pour in a child, the parent only drains the queue (`pour run --no-tui` shape)
- on:      the pour in a child, the dashboard drawing it in a real terminal (tmux, 160x50)
- thread:  the pour in a thread of the dashboard's own process (what `live` exists to avoid)

Then the plot render cost: the three dashboard plots built at 160x50 with this package's
braille plot versus textual-plotext (plotext) on the same data, and the frame rate reached.

    .venv/bin/python bench/bench_tui.py [--reps 3]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from pourcli.control import TickRecord
from pourcli.jobs import pour_job
from pourcli.live import start
from pourcli.rate import TICK_HZ
from pourcli.rig.base import WallClock
from pourcli.rig.factory import RigSettings
from pourcli.stream import JobFinished
from pourcli.tui.app import PourDashboard, yield_cpu_to_loop
from pourcli.tui.widgets.plot import Series, TimePlot
from pourcli.workflow import PourJob, PourRequest, run_job

SIZE = (160, 50)
DT = 1.0 / TICK_HZ


def timed_pour_job(job: PourJob, *, on_tick, abort) -> dict:
    """`pour_job`, also keeping when every tick started (in the child: nothing is dropped)."""
    starts: list[float] = []

    def keep(rec) -> None:
        if isinstance(rec, TickRecord):
            starts.append(rec.t_s + rec.lateness_s)
        on_tick(rec)

    outcome = pour_job(job, on_tick=keep, abort=abort)
    return {"starts": starts, "status": outcome.summary["status"]}


def floor_job(n_ticks: int, *, on_tick, abort) -> dict:
    clock = WallClock()
    t0 = clock.now()
    starts = []
    for i in range(n_ticks):
        clock.sleep_until(t0 + i * DT)
        starts.append(clock.now() - t0)
    return {"starts": starts, "status": "ok"}


def jitter_ms(starts: list[float]) -> np.ndarray:
    return np.abs(np.diff(np.asarray(starts)) - DT) * 1000


def the_job(seed: int) -> PourJob:
    return PourJob(PourRequest(100), seed=seed, rig=RigSettings(realtime=True), session="bench-tui-runs")


# -- cases ----------------------------------------------------------------------------------
def case_floor(seed: int) -> dict:
    return start(floor_job, 600).wait()


def case_off(seed: int) -> dict:
    live = start(timed_pour_job, the_job(seed))
    try:
        return live.wait()
    finally:
        live.close()


def case_on(seed: int) -> dict:
    """The dashboard in a real terminal: this script again, inside a 160x50 tmux session."""
    out = Path(tempfile.mkdtemp()) / "on.json"
    name = f"bench-tui-{os.getpid()}"
    # A tmux server of its own (-L); COLUMNS/LINES from the caller would override the pane size.
    cmd = f"env -u COLUMNS -u LINES {sys.executable} {Path(__file__).resolve()} --child-on {seed} {out}"
    tmux = ["tmux", "-L", name]
    subprocess.run([*tmux, "new-session", "-d", "-s", name, "-x", str(SIZE[0]), "-y", str(SIZE[1]), cmd],
                   check=True)
    deadline = time.monotonic() + 120
    alive = True
    while not out.exists() and alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = subprocess.run([*tmux, "has-session", "-t", name], capture_output=True).returncode == 0
    subprocess.run([*tmux, "kill-server"], capture_output=True)
    if not out.exists():
        raise SystemExit(f"the dashboard case failed: run `{cmd}` by hand to see why")
    return json.loads(out.read_text())


def child_on(seed: int, out: Path) -> None:
    if tuple(shutil.get_terminal_size()) != SIZE:
        raise SystemExit(f"the terminal is {tuple(shutil.get_terminal_size())}, not {SIZE}")
    live = start(timed_pour_job, the_job(seed), quiet=True)
    if not os.environ.get("BENCH_UI_SAME_PRIORITY"):
        yield_cpu_to_loop()  # as run_with_dashboard does
    app = _MeasuredDashboard(live)
    app.run()
    live.close()
    result = live.value() | app.figures()
    out.write_text(json.dumps(result))


def case_thread(seed: int) -> dict:
    """The loop as a thread of the UI process, the dashboard headless at 160x50 (rendering, no terminal)."""
    source = _ThreadSource(the_job(seed))
    app = _MeasuredDashboard(source)

    async def run() -> None:
        async with app.run_test(size=SIZE):
            while app.finished is None:
                await asyncio.sleep(0.05)

    asyncio.run(run())
    return {"starts": source.starts, "status": source.status} | app.figures()


class _ThreadSource:
    def __init__(self, job: PourJob) -> None:
        self.starts: list[float] = []
        self.status = ""
        self._records: list = []
        self._lock = threading.Lock()
        self._abort = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(job,), daemon=True)
        self._thread.start()

    def _run(self, job: PourJob) -> None:
        def keep(rec: TickRecord) -> None:
            self.starts.append(rec.t_s + rec.lateness_s)
            with self._lock:
                self._records.append(rec)

        self.status = run_job(job, on_tick=keep, abort=self._abort).summary["status"]
        with self._lock:
            self._records.append(JobFinished(value=None))

    def drain(self) -> list:
        with self._lock:
            out, self._records = self._records, []
        return out

    def abort(self) -> None:
        self._abort.set()


class _MeasuredDashboard(PourDashboard):
    """Counts plot redraws between the first tick and the end of the job, then closes."""

    first_tick_at: float | None = None
    ended_at: float | None = None
    frames_at_start = 0
    frames_total = 0

    def _frames(self) -> int:
        return sum(p.frames for p in self.query(TimePlot))

    def handle(self, rec) -> None:
        if isinstance(rec, TickRecord) and self.first_tick_at is None:
            self.first_tick_at, self.frames_at_start = time.perf_counter(), self._frames()
        super().handle(rec)
        if isinstance(rec, JobFinished):
            self.ended_at = time.perf_counter()
            self.frames_total = self._frames() - self.frames_at_start
            self.set_timer(0.3, self.exit)

    def figures(self) -> dict:
        seconds = (self.ended_at or time.perf_counter()) - (self.first_tick_at or 0.0)
        return {"fps": self.frames_total / 3 / seconds}  # three plots per frame


# -- plot render cost -----------------------------------------------------------------------
def render_cost(reps: int = 30) -> dict[str, float]:
    """ms to build the three plots of one 160x50 frame from a 10 s pour (600 ticks)."""
    t = np.arange(600) / TICK_HZ
    angle = np.clip(np.cumsum(np.where(t < 6, 20, -30)) / TICK_HZ, 0, None)
    omega = np.gradient(angle, t)
    poured = np.clip((t - 1) ** 2 * 8, 0, 103)
    w, h = SIZE[0] - 36, (SIZE[1] - 1) // 3  # each plot's size in the dashboard layout
    plots = [(TimePlot("a", [Series("a", "red")], y_span=(0, 90)), [angle]),
             (TimePlot("v", [Series("c", "red"), Series("m", "blue")], y_span=(-30, 30)), [omega, omega]),
             (TimePlot("p", [Series("p", "red"), Series("t", "blue", dash=2)], y_span=(0, 115)),
              [poured, np.full_like(t, 100.0)])]

    def braille() -> None:
        for plot, ys in plots:
            plot._t, plot._ys = t, ys  # not mounted: build its strips directly, as a redraw does
            plot._build(w, h)

    import plotext as plt

    def plotext() -> None:
        for _, ys in plots:
            plt.clf()
            plt.plotsize(w, h)
            for y in ys:
                plt.plot(t, y)
            plt.build()

    full = TimePlot("v", [Series("c", "red"), Series("m", "blue")], y_span=(-30, 30))
    full._t, full._ys = t, [omega, poured]

    def braille_full() -> None:  # one plot filling 160x50: compare research §1 (textual-plot 6.6 ms)
        full._build(*SIZE)

    out = {}
    for name, fn in (("braille", braille), ("plotext", plotext), ("braille_full", braille_full)):
        fn()
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = float(np.median(times) * 1000)
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--cases", default="floor,off,thread,on", help="comma-separated subset (floor first)")
    parser.add_argument("--child-on", nargs=2, metavar=("SEED", "OUT"))
    args = parser.parse_args()
    os.environ.setdefault("POUR_HOME", tempfile.mkdtemp(prefix="bench-tui-"))
    if args.child_on:
        child_on(int(args.child_on[0]), Path(args.child_on[1]))
        return
    known = {"floor": case_floor, "off": case_off, "thread": case_thread, "on": case_on}
    cases = {name: known[name] for name in ["floor", *args.cases.split(",")] if name in known}
    if "on" in cases and not shutil.which("tmux"):
        del cases["on"]
        print("tmux not found: the 'on' case (a real terminal) is skipped", file=sys.stderr)
    results: dict[str, list[dict]] = {name: [] for name in cases}
    load_before = os.getloadavg()[0]
    for rep in range(args.reps):  # interleaved, so machine load hits every case alike
        for name, fn in cases.items():
            results[name].append(fn(seed=rep + 1))
    print(f"loop period jitter |period - 16.67 ms| in ms, {args.reps} pours per case, terminal {SIZE[0]}x{SIZE[1]}, "
          f"load average {load_before:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'case':<8}{'ticks':>7}{'ok':>4}{'p50':>8}{'p90':>8}{'p99':>8}{'max':>8}{'>1ms':>7}{'p99/floor':>11}"
          f"{'plot fps':>10}")
    floor_p99 = np.percentile(np.concatenate([jitter_ms(r["starts"]) for r in results["floor"]]), 99)
    for name, runs in results.items():
        j = np.concatenate([jitter_ms(r["starts"]) for r in runs])
        p50, p90, p99 = np.percentile(j, [50, 90, 99])
        fps = [r["fps"] for r in runs if "fps" in r]
        fps_s = f"{np.median(fps):10.1f}" if fps else f"{'-':>10}"
        ok = sum(r["status"] == "ok" for r in runs)
        late = f"{np.mean(j > 1.0):6.1%}"
        print(f"{name:<8}{len(j):>7}{ok:>4}{p50:8.3f}{p90:8.3f}{p99:8.3f}{j.max():8.2f}{late:>7}"
              f"{p99 / floor_p99:11.2f}{fps_s}")
    cost = render_cost()
    print(f"\nthree plots, one 160x50 frame: braille {cost['braille']:.2f} ms, plotext {cost['plotext']:.2f} ms "
          f"(plotext/braille = {cost['plotext'] / cost['braille']:.1f}x; "
          f"max fps {1000 / cost['braille']:.0f} vs {1000 / cost['plotext']:.0f})")
    print(f"one plot filling 160x50, two series of 600 points: braille {cost['braille_full']:.2f} ms")


if __name__ == "__main__":
    main()
