"""Options shared by the commands that pour, and the check of `--twin`."""

from __future__ import annotations

from typing import Annotated

import typer

from pourcli.errors import BadInput

ScaleOpt = Annotated[
    str | None,
    typer.Option("--scale", metavar="CLASS",
                 help="Scale class of the simulated rig: ft-sensor, lab-balance, load-cell (10/s) or load-cell-80 "
                      "[default: [sim] scale of the rig configuration, else ft-sensor]."),
]


def check_twin(name: str | None, rig: str = "sim", scale: str | None = None) -> str | None:
    """`--twin NAME` of a pouring command: the twin must exist, the rig be the simulated one, and no
    `--scale` be given (a twin brings its own scale)."""
    if name is None:
        return None
    if rig != "sim":
        raise BadInput("--twin needs the simulated rig (--rig sim)")
    if scale is not None:
        raise BadInput("--scale does not apply with --twin: the twin brings its own scale")
    from pourcli.twin import store

    return store.load(name).name
