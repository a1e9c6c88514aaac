"""Benchmark: what a user waits for at the prompt, as fresh processes (median of N runs each).

Times `pour --help`, `pour containers`, `pour sessions` and `pour show TRIAL` on a small workspace
and one `pour run --target 150 --json` on the simulated rig, with wall time and peak RSS, against
baselines measured in the same run: `python -c pass`, `python -c "import numpy"`, and the imports
no command can do without: typer and rich (every command), plus numpy and h5py (a pour writes an
HDF5 trial). Also says whether a pour imported torch, scipy or pydantic.

The rows are measured round-robin (one of each per round), so that a change in the machine's load
spreads over all of them. Bytecode is cached (in the temporary folder) and every command runs once
before it is timed, as an installed `pour` runs: without a cache (PYTHONDONTWRITEBYTECODE) every
start compiles pourcli's sources again.

Run: .venv/bin/python bench/bench_startup.py [--repeat 5] [--against DIR]. The commands run in a
temporary workspace, so PYTHONPATH picks the checkout measured; `--against DIR` measures the
checkout in DIR in the same rounds (e.g. the main branch before a change) and prints the ratio.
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
PY = sys.executable


def timed(argv: list[str], env: dict[str, str]) -> tuple[float, float, float, str]:
    """(wall seconds, peak RSS in MB, CPU seconds, stdout) of one fresh process."""
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(argv, env=env, cwd=env["POUR_HOME"], stdout=subprocess.PIPE, stderr=err, text=True)
        out = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        if code := os.waitstatus_to_exitcode(status):
            err.seek(0)
            raise SystemExit(f"{' '.join(argv)} exited with {code}: {err.read().strip()[-300:]}")
    return wall, usage.ru_maxrss / 1024, usage.ru_utime + usage.ru_stime, out


def heavy_imports(env: dict[str, str]) -> str:
    """The heavy modules one `pour run --json` imports."""
    probe = ("import sys, runpy; sys.argv = ['pour', 'run', '--target', '150', '--json', '--seed', '3']\n"
             "try:\n    runpy.run_module('pourcli', run_name='__main__')\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('torch', 'scipy', 'h5py', 'textual', 'matplotlib', 'pydantic')"
             " if m in sys.modules), file=sys.stderr)")
    err = subprocess.run([PY, "-c", probe], env=env, cwd=env["POUR_HOME"], capture_output=True, text=True).stderr
    return err.strip().splitlines()[-1] if err.strip() else "?"


def checkout_env(home: Path, checkout: str | None) -> dict[str, str]:
    """The environment of the commands: the workspace `home`, the checkout on PYTHONPATH, a bytecode cache."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if checkout is not None:
        env["PYTHONPATH"] = checkout
    tag = "against" if checkout is not None else "measured"
    return {**env, "POUR_HOME": str(home), "POUR_RIG_CONFIG": str(home / "rig.toml"),
            "PYTHONPYCACHEPREFIX": str(home / f".pycache-{tag}")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--against", metavar="DIR", help="a second checkout, measured in the same rounds")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        home = Path(tmp)
        envs = {"": checkout_env(home, None)}
        if args.against:
            envs["against"] = checkout_env(home, str(Path(args.against).resolve()))
        load_before = os.getloadavg()[0]
        first = json.loads(timed([*POUR, "run", "--target", "150", "--json", "--seed", "1"], envs[""])[3])
        timed([*POUR, "sessions"], envs[""])  # builds the session index once, as any first listing does
        pours = home / "pours"  # the timed pours write here, so that the listing stays as small as it was
        pours.mkdir()
        # (label, argv, a command of the checkout: measured in each checkout, the workspace it runs in)
        rows = [
            ("python -c pass", [PY, "-c", "pass"], False, home),
            ("python -c 'import numpy'", [PY, "-c", "import numpy"], False, home),
            ("floor: typer, rich", [PY, "-c", "import typer, rich.console"], False, home),
            ("floor: + numpy, h5py", [PY, "-c", "import typer, rich.console, numpy, h5py"], False, home),
            ("pour --help", [*POUR, "--help"], True, home),
            ("pour containers", [*POUR, "containers"], True, home),
            ("pour sessions", [*POUR, "sessions"], True, home),
            ("pour show TRIAL", [*POUR, "show", first["trial"]], True, home),
            ("pour run --target 150 --json", [*POUR, "run", "--target", "150", "--json", "--seed", "2"], True, pours),
        ]
        runs = [(label, name, argv, {**env, "POUR_HOME": str(workspace)})
                for label, argv, pour, workspace in rows for name, env in envs.items() if pour or not name]
        for _, _, argv, env in runs:  # warm the bytecode cache
            timed(argv, env)
        samples: dict[tuple[str, str], list[tuple[float, float, float]]] = {(lb, n): [] for lb, n, _, _ in runs}
        for _ in range(args.repeat):
            for label, name, argv, env in runs:
                samples[label, name].append(timed(argv, env)[:3])
        heavy = {name: heavy_imports(env) for name, env in envs.items()}
        load = (load_before, os.getloadavg()[0])
    med = {key: tuple(statistics.median(column) for column in zip(*s, strict=True)) for key, s in samples.items()}
    base_pass, base_numpy = med["python -c pass", ""][0], med["python -c 'import numpy'", ""][0]
    print(f"start-up, median of {args.repeat} fresh processes (wall s, peak RSS MB, CPU s, wall to the baselines); "
          f"load average {load[0]:.2f} before, {load[1]:.2f} after")
    for label, name, _, _ in runs:
        if name:
            continue
        wall, rss, cpu = med[label, name]
        line = (f"  {label:<30} {wall:6.3f} s  {rss:6.1f} MB  {cpu:6.3f} s cpu   x{wall / base_pass:5.1f} pass   "
                f"x{wall / base_numpy:4.2f} numpy")
        if (label, "against") in med:
            before, before_rss, before_cpu = med[label, "against"]
            line += (f"   against: {before:6.3f} s  {before_rss:6.1f} MB  {before_cpu:6.3f} s cpu  "
                     f"(wall x{wall / before:4.2f}, cpu x{cpu / before_cpu:4.2f})")
        print(line)
    for name, modules in heavy.items():
        print(f"  heavy modules a pour imports{' (against)' if name else ''}: {modules}")


if __name__ == "__main__":
    main()
