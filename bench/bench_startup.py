"""Benchmark: what a user waits for at the prompt, as fresh processes (median of N runs each).

Times `pour --help`, `pour containers`, `pour sessions` and `pour show TRIAL` on a small workspace
and one `pour run --target 150 --json` on the simulated rig, with wall time and peak RSS, against
two baselines measured in the same run: `python -c pass` and `python -c "import numpy"`. Also says
whether a pour imported torch or scipy. Run: .venv/bin/python bench/bench_startup.py [--repeat 3]
(the commands run in a temporary workspace: set PYTHONPATH to measure a checkout other than the installed one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POUR = [sys.executable, "-m", "pourcli"]


def timed(argv: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """(wall seconds, peak RSS in MB, stdout) of one fresh process."""
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(argv, env=env, cwd=env["POUR_HOME"], stdout=subprocess.PIPE, stderr=err, text=True)
        out = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        if code := os.waitstatus_to_exitcode(status):
            err.seek(0)
            raise SystemExit(f"{' '.join(argv)} exited with {code}: {err.read().strip()[-300:]}")
    return wall, usage.ru_maxrss / 1024, out


def median_of(argv: list[str], env: dict[str, str], repeat: int) -> tuple[float, float]:
    runs = [timed(argv, env)[:2] for _ in range(repeat)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as home:
        env = {**os.environ, "POUR_HOME": home, "POUR_RIG_CONFIG": str(Path(home) / "rig.toml")}
        first = json.loads(timed([*POUR, "run", "--target", "150", "--json", "--seed", "1"], env)[2])
        timed([*POUR, "sessions"], env)  # builds the session index once, as any first listing does
        rows = [
            ("python -c pass", [sys.executable, "-c", "pass"]),
            ("python -c 'import numpy'", [sys.executable, "-c", "import numpy"]),
            ("pour --help", [*POUR, "--help"]),
            ("pour containers", [*POUR, "containers"]),
            ("pour sessions", [*POUR, "sessions"]),
            ("pour show TRIAL", [*POUR, "show", first["trial"]]),
            ("pour run --target 150 --json", [*POUR, "run", "--target", "150", "--json", "--seed", "2"]),
        ]
        results = {label: median_of(argv, env, args.repeat) for label, argv in rows}
        probe = ("import sys, runpy; sys.argv = ['pour', 'run', '--target', '150', '--json', '--seed', '3']\n"
                 "try:\n    runpy.run_module('pourcli', run_name='__main__')\nexcept SystemExit:\n    pass\n"
                 "print(sorted(m for m in ('torch', 'scipy', 'h5py', 'textual', 'matplotlib') if m in sys.modules),"
                 " file=sys.stderr)")
        heavy = subprocess.run([sys.executable, "-c", probe], env=env, cwd=home, capture_output=True, text=True).stderr
    base_pass, base_numpy = results["python -c pass"][0], results["python -c 'import numpy'"][0]
    print(f"start-up, median of {args.repeat} fresh processes (wall s, peak RSS MB, ratio to the baselines)")
    for label, (wall, rss) in results.items():
        print(f"  {label:<30} {wall:6.3f} s  {rss:6.1f} MB   x{wall / base_pass:5.1f} pass   "
              f"x{wall / base_numpy:4.2f} numpy")
    print(f"  heavy modules a pour imports: {heavy.strip().splitlines()[-1] if heavy.strip() else '?'}")


if __name__ == "__main__":
    main()
