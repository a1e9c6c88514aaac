"""`pour containers` and `pour materials`: the shipped (and user-extended) library."""

from __future__ import annotations

from typing import Annotated

import typer

from pourcli.cli.output import print_columns, print_json
from pourcli.containers import load_library

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document.")]


def containers(json: JsonOpt = False) -> None:
    """List source containers with height, body diameter and capacity."""
    lib = load_library()
    rows = [
        {
            "id": c.id,
            "name": c.name,
            "H_mm": c.H_mm,
            "D_mm": c.D_mm,
            "kappa_per_mm": round(c.kappa_per_mm, 5),
            "capacity_ml": round(c.capacity_ml, 1),
            "default_fill_ml": c.default_fill_ml,
            "bottle": c.is_bottle,
            "training": c.training,
            "evaluation": c.evaluation,
        }
        for c in lib.containers.values()
    ]
    if json:
        print_json(rows)
        return
    lines = []
    for r in rows:
        sets = "/".join(s for s, on in (("training", r["training"]), ("evaluation", r["evaluation"])) if on) or "user"
        shape = "bottle" if r["bottle"] else "cup"
        lines.append((r["id"], f"{r['H_mm']:.0f}", f"{r['D_mm']:.0f}", f"{r['capacity_ml']:.0f}", shape, sets))
    print_columns("Source containers", ("id", "H (mm)", "D (mm)", "capacity (mL)", "shape", "set"), lines,
                  right=(1, 2, 3))


def materials(json: JsonOpt = False) -> None:
    """List materials with density and viscosity (grains: bulk density, angle of repose)."""
    lib = load_library()
    rows = [
        {
            "id": m.id,
            "name": m.name,
            "kind": m.kind,
            "unit": m.unit,
            "density_g_per_ml": m.density_g_per_ml,
            "viscosity_cP": None if m.is_granular else m.viscosity_cP,
            "repose_deg": m.repose_deg if m.is_granular else None,
        }
        for m in lib.materials.values()
    ]
    if json:
        print_json(rows)
        return
    lines = []
    for r in rows:
        visc = "" if r["viscosity_cP"] is None else f"{r['viscosity_cP']:g}"
        repose = "" if r["repose_deg"] is None else f"{r['repose_deg']:g}"
        lines.append((r["id"], r["kind"], f"{r['density_g_per_ml']:g}", visc, repose, r["unit"]))
    print_columns("Materials", ("id", "kind", "density (g/mL)", "viscosity (cP)", "repose (deg)", "unit"), lines,
                  right=(2, 3, 4))


def register(app: typer.Typer) -> None:
    app.command()(containers)
    app.command()(materials)
