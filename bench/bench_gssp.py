"""Benchmark: batch GSSP on the wine bottle, the fine-tune's old fixed epochs against its early stop.

One run is `pour gssp --mode batch --container wine-bottle --eval-pours 10 --json`: 36 practices
with M0, 10 evaluation pours before and 10 after, and one fine-tune, in a fresh process and
workspace. The practices and evaluation pours are the same in both (fixed seeds), so only the
fine-tune differs:
- fixed: the policy before early stopping (lr 1e-3, all 300 epochs of `gssp.DEFAULT_EPOCHS`),
- early stop: the fine-tune's defaults (`learn.train.FINE_TUNE_LR`, `FINE_TUNE_PATIENCE`).
The two alternate per seed (A/B), and each run prints its wall time, epochs and the evaluation's
mu_e before and after. Run: .venv/bin/python bench/bench_gssp.py [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POLICIES = {
    "fixed": "train.FINE_TUNE_LR, train.FINE_TUNE_PATIENCE = 1e-3, 0\n",
    "early stop": "",
}
RUN = """\
import sys
from pourcli.cli import main
from pourcli.learn import train
{policy}
main(["gssp", "--mode", "batch", "--container", "wine-bottle", "--material", "water", "--eval-pours", "10",
      "--seed", "{seed}", "--session", "bench", "--json"])
"""


def one_run(policy: str, seed: int) -> dict:
    """Wall time, epochs run and mu_e before/after of one batch GSSP in a fresh process and workspace."""
    with tempfile.TemporaryDirectory() as home:
        env = {**os.environ, "POUR_HOME": home, "POUR_RIG_CONFIG": str(Path(home) / "rig.toml")}
        code = RUN.format(policy=POLICIES[policy], seed=seed)
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=home, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            raise SystemExit(f"{policy}: pour gssp exited with {proc.returncode}: {proc.stderr.strip()[-300:]}")
        doc = json.loads(proc.stdout)
        card = json.loads((Path(home) / "models" / doc["new_model"] / "card.json").read_text())
        state = json.loads((Path(home) / "sessions" / "bench" / "gssp-state.json").read_text())
    after = state["after"]["pours"]
    ok = [abs(p["error"]) for p in after if p["status"] == "ok"]
    return {"wall": wall, "epochs": card["epochs_run"], "train_s": card["metrics"]["train_seconds"],
            "before": doc["before"], "after": doc["after"], "mu_e_ok": statistics.mean(ok) if ok else math.nan,
            "not_ok": [f"{p['target']:g} of {p['initial']:g}: {p['status']} ({p['status_reason']})"
                       for p in after if p["status"] != "ok"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {p: [] for p in POLICIES}
    print("batch GSSP, wine bottle · water, 36 practices + 2 x 10 evaluation pours + fine-tune (M0 -> M1)")
    for seed in args.seeds:
        for policy in POLICIES:
            r = one_run(policy, seed)
            runs[policy].append(r)
            b, a = r["before"], r["after"]
            print(f"  seed {seed}  {policy:<10}  {r['wall']:6.1f} s (fine-tune {r['train_s']:5.1f} s, "
                  f"{r['epochs']:3d} epochs)   mu_e before {b['mu_e']:6.2f} mL -> after {a['mu_e']:6.2f} mL "
                  f"(sigma_e {a['sigma_e']:.2f}; {r['mu_e_ok']:.2f} mL over the ok pours; not ok: "
                  f"{'; '.join(r['not_ok']) or 'none'})", flush=True)
    fixed, early = runs["fixed"], runs["early stop"]
    wall_f, wall_e = (statistics.median(r["wall"] for r in rs) for rs in (fixed, early))
    mu_f, mu_e = (statistics.mean(r["after"]["mu_e"] for r in rs) for rs in (fixed, early))
    ok_f, ok_e = (statistics.mean(r["mu_e_ok"] for r in rs) for rs in (fixed, early))
    train_f, train_e = (statistics.median(r["train_s"] for r in rs) for rs in (fixed, early))
    print(f"median wall: fixed {wall_f:.1f} s, early stop {wall_e:.1f} s (ratio {wall_e / wall_f:.2f}x); fine-tune "
          f"{train_f:.1f} s -> {train_e:.1f} s; mean mu_e after: fixed {mu_f:.2f} mL, early stop {mu_e:.2f} mL "
          f"(ok pours: {ok_f:.2f} / {ok_e:.2f} mL)")


if __name__ == "__main__":
    main()
