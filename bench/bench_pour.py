"""How long one whole simulated pour takes in fast mode, as practice, evaluation and GSSP pour it.

Run: .venv/bin/python bench/bench_pour.py [--pours 6] [--repeats 3]
Each scenario pours `--pours` seeded requirements with M0 through `pouring.pour_and_write` (a fresh
seeded `SimRig` from the rig factory, the 60 Hz loop with its filter, policy and guards, the trial
written to a temporary session), the same pours in every repeat. It prints per pour the wall and CPU
time, the simulated time poured against each (x real time), and the CPU time against a rig-free
baseline measured in the same run: the bare 60 Hz loop (a VirtualClock and a numpy mean per tick)
over the same number of ticks. It also shows the share of the trial write (gzip level 4 and fsync)
in the CPU time. The best repeat counts; the CPU time is less sensitive than the wall time to
other work on a loaded machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pourcli import sessions
from pourcli.containers import load_library
from pourcli.control import LoopConfig
from pourcli.learn import registry
from pourcli.pouring import pour_and_write
from pourcli.rate import TICK_HZ
from pourcli.rig.base import VirtualClock
from pourcli.rig.factory import RigSettings, make_rig
from pourcli.task import PourTask

SCENARIOS = (("wine-bottle", "water", 600.0, 200.0), ("red-cup", "water", 400.0, 150.0))


def bare_loop_s(ticks: int) -> float:
    """CPU seconds of the rig-free baseline over `ticks` ticks."""
    clock, samples = VirtualClock(), np.zeros(17)
    start = time.process_time()
    for k in range(1, ticks + 1):
        clock.sleep_until(k / TICK_HZ)
        float(np.mean(samples))
    return time.process_time() - start


def timed_pours(policy, task: PourTask, seeds: range, session: Path) -> tuple[float, float, float, int]:
    """(wall s, CPU s, CPU s of the trial writes, ticks) over one pour per seed."""
    write_cpu = 0.0
    real_write = sessions.write_trial

    def write(folder: Path, trial: sessions.Trial) -> Path:
        nonlocal write_cpu
        t0 = time.process_time()
        try:
            return real_write(folder, trial)
        finally:
            write_cpu += time.process_time() - t0

    sessions.write_trial = write  # (pour_and_write calls it through the module)
    ticks = 0
    try:
        cpu, wall = time.process_time(), time.perf_counter()
        for seed in seeds:
            trial = pour_and_write(make_rig(RigSettings(), task, seed), policy, task, session, loop=LoopConfig(),
                                   kind="eval", seed=seed)
            ticks += len(trial.t_s)
        return time.perf_counter() - wall, time.process_time() - cpu, write_cpu, ticks
    finally:
        sessions.write_trial = real_write


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pours", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    lib = load_library()
    policy = registry.load_model("M0").policy()
    print(f"load average {os.getloadavg()[0]:.2f}; {args.pours} pours of M0 per scenario, best of {args.repeats}")
    with tempfile.TemporaryDirectory() as folder:
        session = Path(folder)
        for container, material, initial, target in SCENARIOS:
            m = lib.material(material)
            task = PourTask(lib.container(container), m, m.to_grams(initial), m.to_grams(target))
            seeds = range(args.pours)
            timed_pours(policy, task, range(1), session)  # warm: tilt tables, h5py, the scale's blocks
            runs = [timed_pours(policy, task, seeds, session) for _ in range(args.repeats)]
            wall, cpu, write, ticks = (min(r[i] for r in runs) for i in range(4))
            base = min(bare_loop_s(ticks) for _ in range(max(9, args.repeats)))  # short: more tries
            n, sim_s = args.pours, ticks / TICK_HZ
            print(f"{container}/{material} {initial:g}->{target:g}: {ticks / n:4.0f} ticks a pour "
                  f"({sim_s / n:4.1f} s simulated), {1000 * wall / n:5.0f} ms wall, {1000 * cpu / n:5.0f} ms CPU "
                  f"a pour: {sim_s / wall:3.0f}x real time (CPU {sim_s / cpu:3.0f}x), CPU {cpu / base:4.1f}x the "
                  f"bare loop, trial write {100 * write / cpu:2.0f}% of the CPU time")


if __name__ == "__main__":
    main()
