"""How fast the simulated rig runs an 8 s pour in fast mode, against real time and a bare loop.

Run: .venv/bin/python bench/bench_sim.py
Prints, per scenario, the time of 8 simulated seconds driven by a 60 Hz loop (sleep, read,
command) as wall and CPU time, the speed-up over real time by each (the goal is >= 500x: an 8 s
pour in <= 16 ms), the ratio against the same loop on a rig-free baseline (a VirtualClock with the
pour loop's tick mean of the samples, `signal.tick_mean`) measured in the same run, and the
physics' share of the wall time (the rest: the scale, the reading, the loop). Each figure is the
best of REPEATS runs; the CPU time is less sensitive than the wall time to other work on a loaded
machine, but not to the machine itself: on the shared 2-core machine of this project the same code
read 387x to 811x real time for the red cup over one day, so compare against the same run.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pourcli.containers import load_library
from pourcli.rig.base import VirtualClock
from pourcli.rig.sim import SimRig, tilt_tables
from pourcli.signal import tick_mean
from pourcli.task import PourTask

POUR_S = 8.0
TICK_S = 1.0 / 60.0
REPEATS = 9


def pour_velocity(t: float) -> float:
    return 20.0 if t < 4.0 else -30.0 if t < 6.0 else 0.0


def timed_pour(container: str, material: str, amount: float) -> tuple[float, float, float]:
    """(wall time, CPU time, wall time of the physics) of the pour, in seconds."""
    lib = load_library()
    m = lib.material(material)
    rig = SimRig(PourTask(lib.container(container), m, m.to_grams(amount), math.nan), seed=0)
    physics = 0.0
    cpu = time.process_time()
    start = time.perf_counter()
    with rig:
        for k in range(1, int(POUR_S / TICK_S) + 1):
            rig.clock.sleep_until(k * TICK_S)
            t0 = time.perf_counter()
            rig._advance()  # the physics alone; read() then only samples the scale
            physics += time.perf_counter() - t0
            reading = rig.read()
            tick_mean(reading.weight_g, 0.0)  # what the pour loop makes of the samples each tick
            rig.command_velocity(pour_velocity(k * TICK_S))
    return time.perf_counter() - start, time.process_time() - cpu, physics


def baseline_loop() -> float:
    clock = VirtualClock()
    samples = np.zeros(17)
    start = time.perf_counter()
    for k in range(1, int(POUR_S / TICK_S) + 1):
        clock.sleep_until(k * TICK_S)
        tick_mean(samples, 0.0)
    return time.perf_counter() - start


def main() -> None:
    lib = load_library()
    t0 = time.perf_counter()
    tilt_tables(lib.container("blue-bottle"))
    print(f"tilt tables for one container (first use: computed, or loaded from the disk cache): "
          f"{1000 * (time.perf_counter() - t0):.0f} ms")
    base = min(baseline_loop() for _ in range(REPEATS))
    print(f"baseline 60 Hz loop without a rig, {POUR_S:.0f} s: {1000 * base:.2f} ms")
    for scenario in (("red-cup", "water", 400), ("wine-bottle", "water", 600), ("red-cup", "syrup", 400),
                     ("red-cup", "rice", 300)):
        timed_pour(*scenario)  # warm the tables
        runs = [timed_pour(*scenario) for _ in range(REPEATS)]
        wall, cpu, physics = (min(r[i] for r in runs) for i in range(3))
        print(f"{'/'.join(map(str, scenario)):22s} {POUR_S:.0f} s pour: {1000 * wall:5.1f} ms wall, "
              f"{1000 * cpu:5.1f} ms CPU: {POUR_S / wall:4.0f}x real time (CPU {POUR_S / cpu:4.0f}x), "
              f"{wall / base:4.1f}x the bare loop, physics {100 * physics / wall:2.0f}% of the wall time")


if __name__ == "__main__":
    main()
