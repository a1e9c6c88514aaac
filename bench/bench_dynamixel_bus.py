"""Cost of one Dynamixel exchange: dynamixel-sdk's stock port (non-blocking polling) against
pourcli's `BlockingPortHandler` (0.5 ms blocking reads), both talking to the MX-64 emulator.

Prints, for each, the wall time of a Present_Position read (median, p99) and the CPU time the
driver thread burns per read, then the ratios against the stock port measured in the same run.

    .venv/bin/python bench/bench_dynamixel_bus.py [--reads 2000] [--protocol 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import dynamixel_sdk
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from emulators.dynamixel import DynamixelEmulator  # noqa: E402

from pourcli.rig.hardware import bus as bus_module  # noqa: E402
from pourcli.rig.hardware.bus import DynamixelBus, set_sdk_latency_timer  # noqa: E402
from pourcli.rig.hardware.tables import model_for_protocol  # noqa: E402


def measure(port_class: type, protocol: int, reads: int) -> dict[str, float]:
    original = bus_module.BlockingPortHandler
    bus_module.BlockingPortHandler = port_class  # the bus builds its port from this name
    try:
        with DynamixelEmulator(protocol=protocol) as emu:
            bus = DynamixelBus(emu.port, 1_000_000, 1, model_for_protocol(protocol), retries=3)
            bus.open()
            bus.write("Return_Delay_Time", 0)
            wall, cpu0 = [], time.thread_time()
            for _ in range(reads):
                t0 = time.perf_counter()
                bus.read("Present_Position")
                wall.append(time.perf_counter() - t0)
            cpu = (time.thread_time() - cpu0) / reads
            bus.close()
    finally:
        bus_module.BlockingPortHandler = original
    w = np.array(wall) * 1000
    return {"median_ms": float(np.median(w)), "p99_ms": float(np.percentile(w, 99)), "cpu_ms": cpu * 1000,
            "comm_errors": bus.stats.comm_errors}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reads", type=int, default=2000)
    ap.add_argument("--protocol", type=int, default=2, choices=(1, 2))
    args = ap.parse_args()
    set_sdk_latency_timer(4.0)
    stock = measure(dynamixel_sdk.PortHandler, args.protocol, args.reads)
    ours = measure(bus_module.BlockingPortHandler, args.protocol, args.reads)
    for name, r in (("stock PortHandler", stock), ("BlockingPortHandler", ours)):
        print(f"{name:20s} median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  "
              f"driver CPU {r['cpu_ms']:.3f} ms/read  comm errors {r['comm_errors']}")
    print(f"ratio (ours / stock): median {ours['median_ms'] / stock['median_ms']:.2f}x  "
          f"p99 {ours['p99_ms'] / stock['p99_ms']:.2f}x  CPU {ours['cpu_ms'] / stock['cpu_ms']:.2f}x")


if __name__ == "__main__":
    main()
