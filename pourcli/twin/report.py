"""The fit report of a twin (JSON) and its plot: held-out pours, default simulator vs twin."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pourcli.twin.fit import FitResult

ROUND = 3


def _r(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), ROUND)


def fit_report(result: FitResult) -> dict:
    """Parameters default vs twin, and for each held-out pour the trace RMS and final-amount error of both."""
    density = result.train[0].material.density_g_per_ml
    rows = []
    for h in result.comparison:
        rows.append({
            "trial": h.name,
            "recorded_g": _r(h.recorded_g),
            "default": {"trace_rms_g": _r(h.default.rms_g), "final_error_g": _r(h.default.final_error_g),
                        "final_error_ml": _r(h.default.final_error_g / density)},
            "twin": {"trace_rms_g": _r(h.twin.rms_g), "final_error_g": _r(h.twin.final_error_g),
                     "final_error_ml": _r(h.twin.final_error_g / density)},
        })

    def summary(side: str) -> dict:
        preds = [getattr(h, side) for h in result.comparison]
        return {
            "trace_rms_g": _r(float(np.sqrt(np.mean([p.rms_g**2 for p in preds])))),
            "max_abs_final_error_ml": _r(max(abs(p.final_error_g) for p in preds) / density),
            "mean_abs_final_error_ml": _r(float(np.mean([abs(p.final_error_g) for p in preds])) / density),
        }

    return {
        "params": result.params.to_json(),
        "defaults": result.defaults.to_json(),
        "train_trials": len(result.train),
        "held_out_trials": len(result.held_out),
        "train_trace_rms_g": _r(result.train_rms_g),
        "motor_lag_angle_rms_deg": _r(result.motor_lag_rms_deg),
        "motor_lag_identified": result.motor_lag_rms_deg is not None,
        "evaluations": result.evaluations,
        "held_out": rows,
        "held_out_summary": {"default": summary("default"), "twin": summary("twin")},
    }


def plot(result: FitResult, out: Path, max_panels: int = 4) -> None:
    """A recorded weight trace against the default simulator and the twin, per held-out pour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = list(zip(result.held_out, result.comparison, strict=True))[:max_panels]
    fig, axes = plt.subplots(len(pairs), 1, figsize=(8, 2.8 * len(pairs)), squeeze=False)
    for ax, (rec, h) in zip(axes[:, 0], pairs, strict=True):
        ax.plot(rec.raw_t_s, rec.tared_g, color="black", lw=1.2, label="recorded")
        ax.plot(rec.raw_t_s, h.default.tared_g, color="tab:red", lw=1, ls="--",
                label=f"default simulator (RMS {h.default.rms_g:.1f} g, final {h.default.final_error_g:+.1f} g)")
        ax.plot(rec.raw_t_s, h.twin.tared_g, color="tab:blue", lw=1,
                label=f"twin (RMS {h.twin.rms_g:.1f} g, final {h.twin.final_error_g:+.1f} g)")
        ax.set_title(rec.name, fontsize=9)
        ax.set_ylabel("weight (g)")
        ax.legend(fontsize=7, loc="lower right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
