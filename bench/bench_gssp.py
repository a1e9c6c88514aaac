"""Benchmark: batch GSSP on the wine bottle, the fine-tune's defaults against the schedule before them.

One run is `pour gssp --mode batch --container wine-bottle --eval-pours 10 --json`: 36 practices
with M0, 10 evaluation pours before and 10 after, and one fine-tune, in a fresh process and
workspace. The practices and evaluation pours are the same in both (fixed seeds), so only the
fine-tune differs:
- 300 at 1e-3: the schedule before (gradual GSSP's still),
- defaults: batch GSSP's `gssp.state.DEFAULT_LR` (3e-3) for its `DEFAULT_EPOCHS` (240).
With `--against DIR` (another checkout, e.g. `git archive main | tar -x -C DIR`) the comparison is
of the code instead: this checkout's defaults against DIR's, e.g. a faster cell that must keep the
accuracy. The two alternate per seed (A/B), and each run prints its wall time, the fine-tune's
seconds, epochs and best epoch, and the evaluation's mu_e before and after.
Run: .venv/bin/python bench/bench_gssp.py [--seeds 0 1] [--container blue-bottle] [--against DIR]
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

POLICIES = {  # (code run before `pour gssp`, extra arguments)
    "300 at 1e-3": ("state.DEFAULT_LR['batch'] = 1e-3\n", ["--epochs", "300"]),
    "defaults": ("", []),
}
RUN = """\
import sys
from pourcli.cli import main
from pourcli.gssp import state
{policy}
main(["gssp", "--mode", "batch", "--container", "{container}", "--material", "water", "--eval-pours", "10",
      "--seed", "{seed}", "--session", "bench", "--json", *{extra!r}])
"""
THIS = Path(__file__).resolve().parents[1]  # the checkout this bench belongs to


def one_run(policy: str, seed: int, container: str, checkout: Path = THIS) -> dict:
    """Wall time, epochs run and mu_e before/after of one batch GSSP in a fresh process and workspace,
    with the code of `checkout`."""
    with tempfile.TemporaryDirectory() as home:
        env = {**os.environ, "POUR_HOME": home, "POUR_RIG_CONFIG": str(Path(home) / "rig.toml"),
               "PYTHONPATH": str(checkout)}
        code = RUN.format(policy=POLICIES[policy][0], extra=POLICIES[policy][1], seed=seed, container=container)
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
    return {"wall": wall, "epochs": card["epochs_run"], "best_epoch": card["best_epoch"],
            "train_s": card["metrics"]["train_seconds"],
            "before": doc["before"], "after": doc["after"], "mu_e_ok": statistics.mean(ok) if ok else math.nan,
            "not_ok": [f"{p['target']:g} of {p['initial']:g}: {p['status']} ({p['status_reason']})"
                       for p in after if p["status"] != "ok"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--container", default="wine-bottle")
    parser.add_argument("--against", type=Path, help="another checkout: compare its default fine-tune with this one's")
    args = parser.parse_args()
    # (label, policy, checkout) of each arm
    arms = ([("against", "defaults", args.against), ("this", "defaults", THIS)] if args.against
            else [(p, p, THIS) for p in POLICIES])
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in arms}
    print(f"batch GSSP, {args.container} · water, 36 practices + 2 x 10 evaluation pours + fine-tune (M0 -> M1)"
          + (f"; this checkout against {args.against}" if args.against else ""))
    for seed in args.seeds:
        for label, policy, checkout in arms:
            r = one_run(policy, seed, args.container, checkout)
            runs[label].append(r)
            b, a = r["before"], r["after"]
            print(f"  seed {seed}  {label:<10}  {r['wall']:6.1f} s (fine-tune {r['train_s']:5.1f} s, "
                  f"{r['epochs']:3d} epochs, best {r['best_epoch']:3d})   mu_e before {b['mu_e']:6.2f} mL -> after "
                  f"{a['mu_e']:6.2f} mL (sigma_e {a['sigma_e']:.2f}; {r['mu_e_ok']:.2f} mL over the ok pours; not ok: "
                  f"{'; '.join(r['not_ok']) or 'none'})", flush=True)
    (name_a, rs_a), (name_b, rs_b) = runs.items()
    wall_a, wall_b = (statistics.median(r["wall"] for r in rs) for rs in (rs_a, rs_b))
    mu_a, mu_b = (statistics.mean(r["after"]["mu_e"] for r in rs) for rs in (rs_a, rs_b))
    ok_a, ok_b = (statistics.mean(r["mu_e_ok"] for r in rs) for rs in (rs_a, rs_b))
    train_a, train_b = (statistics.median(r["train_s"] for r in rs) for rs in (rs_a, rs_b))
    print(f"median wall: {name_a} {wall_a:.1f} s, {name_b} {wall_b:.1f} s (ratio {wall_b / wall_a:.2f}x); "
          f"fine-tune {train_a:.1f} s -> {train_b:.1f} s (ratio {train_b / train_a:.2f}x); mean mu_e after: "
          f"{name_a} {mu_a:.2f} mL, {name_b} {mu_b:.2f} mL (ok pours: {ok_a:.2f} / {ok_b:.2f} mL)")


if __name__ == "__main__":
    main()
