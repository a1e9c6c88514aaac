"""Shared test helpers: fake record streams and recorded trials for the dashboard tests (no child
process, no clock), and the small GSSP settings the practice tests share. Fixtures are in conftest.py."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pourcli import sessions
from pourcli.control import TickRecord
from pourcli.pouring import PourResult
from pourcli.sessions import Status, Trial
from pourcli.stream import JobFinished, LiveRecord, PourContext

TARGET_ML = 100.0


async def wait_for(pilot, condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Let the app run until `condition()` holds (a loaded machine may run its timers late), or time out."""
    for _ in range(int(timeout_s / 0.05)):
        if condition():
            return True
        await pilot.pause(0.05)
    return condition()


def pour_records(n: int = 600, target: float = TARGET_ML) -> list[LiveRecord]:
    """A deterministic pour: tilt at 20 deg/s, flow after 1 s, turn back at -30 deg/s."""
    out: list[LiveRecord] = [PourContext("red-cup", "water", "mL", 1.0, target, "switch-slow")]
    angle = 0.0
    for i in range(n):
        t = i / 60
        w = 0.0 if t < 1 else min(target + 3, (t - 1) ** 2 * 8)
        omega = 20.0 if i < n * 0.6 else -30.0
        angle = max(0.0, angle + omega / 60)
        out.append(TickRecord(i, t, "pour" if omega > 0 else "return", angle, w, w, omega, omega, 0.0002))
    return out


class FakeSource:
    """Hands out `per_poll` records per drain; counts aborts. Ends with a result once the ticks are out."""

    def __init__(self, records: list[LiveRecord], per_poll: int = 10_000, finish: bool = True) -> None:
        self.records = list(records)
        self.per_poll = per_poll
        self.finish = finish
        self.aborts = 0

    def drain(self) -> list[LiveRecord]:
        out, self.records = self.records[: self.per_poll], self.records[self.per_poll:]
        if not self.records and self.finish and (out or self.aborts):
            out += [PourResult(400.0, 100.0, 103.0, 9.5, Status.ABORTED if self.aborts else Status.OK,
                               "aborted by the operator" if self.aborts else "", "mL", 0, "/x/0001-eval.h5"),
                    JobFinished(value="outcome")]
            self.finish = False
        return out

    def abort(self, reason: str = "") -> None:
        self.aborts += 1
        self.records = []  # the loop stops ticking the plots once it turns back upright


def synthetic_trial(seed: int, target_g: float = 100.0) -> Trial:
    """A plausible trial file (for replay) without running the simulator."""
    rng = np.random.default_rng(seed)
    n = 540
    t = np.arange(n) / 60
    angle = np.clip(np.where(t < 5, 20 * t, 100 - 30 * (t - 5)), 0, None)
    w = np.clip((t - 1) ** 2 * 7, 0, target_g + seed)
    omega = np.where(t < 5, 20.0, -30.0)
    return Trial(kind="eval", rig="sim", container="red-cup", H_mm=110.0, D_mm=80.0, material="water",
                 density_g_per_ml=1.0, initial_g=400.0, target_g=target_g, poured_g=target_g + seed,
                 policy="switch-slow", model="", seed=seed, started_at="2026-01-01T00:00:00+00:00",
                 duration_s=9.0, status="ok", status_reason="", t_s=t, angle_deg=angle,
                 weight_tick_g=w + rng.normal(0, 0.1, n), weight_g=w, omega_model_deg_s=omega,
                 omega_cmd_deg_s=omega, weight_raw_g=w, weight_raw_t_s=t, pour_ticks=400)


def write_session(name: str = "demo", n: int = 2) -> list:
    folder = sessions.resolve_session(name, create=True)
    return [sessions.write_trial(folder, synthetic_trial(seed)) for seed in range(1, n + 1)]



# -- practice and GSSP ------------------------------------------------------------------------

SMALL = {"container": "red-cup", "material": "water", "base_model": "M0", "epochs": 3, "eval_pours": 2}


def practice_files(folder: Path) -> list[str]:
    return [p.name for p in sessions.list_trials(folder) if p.name.endswith("-practice.h5")]
