"""Options shared by the commands that pour."""

from __future__ import annotations

from typing import Annotated

import typer

ScaleOpt = Annotated[
    str | None,
    typer.Option("--scale", metavar="CLASS",
                 help="Scale class of the simulated rig: ft-sensor, lab-balance, load-cell (10/s) or load-cell-80 "
                      "[default: [sim] scale of the rig configuration, else ft-sensor]."),
]
