"""Options shared by the commands that pour, and the checks of `--twin` and `--plot`."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

import typer

from pourcli.cli.output import stderr
from pourcli.errors import BadInput

ScaleOpt = Annotated[
    str | None,
    typer.Option("--scale", metavar="CLASS",
                 help="Scale class of the simulated rig: ft-sensor, lab-balance, load-cell (10/s) or load-cell-80 "
                      "[default: [sim] scale of the rig configuration, else ft-sensor]."),
]


def check_twin(name: str | None, rig: str = "sim", scale: str | None = None,
               pours: Iterable[tuple[str, str]] = ()) -> str | None:
    """`--twin NAME` of a pouring command: the twin must exist, the rig be the simulated one, and no
    `--scale` be given (a twin brings its own scale). `pours`: the (container, material) pairs the
    command pours; a note on stderr says which of them the twin was not fitted on."""
    if name is None:
        return None
    if rig != "sim":
        raise BadInput("--twin needs the simulated rig (--rig sim)")
    if scale is not None:
        raise BadInput("--scale does not apply with --twin: the twin brings its own scale")
    from pourcli.containers import load_library
    from pourcli.twin import store

    twin = store.load(name)
    pours = list(pours)
    lib = load_library()
    for container, material in pours:  # an unknown id is its own error, not a note's subject
        lib.container(container), lib.material(material)
    if note := twin_note(twin.name, twin.container, twin.material, pours):
        stderr.print(note)
    return twin.name


def scale_read_by(scale_class: str | None, twin: str | None) -> str | None:
    """The scale class the pours are read by, for the report: a twin's own (it brings its scale)."""
    if twin is None:
        return scale_class
    from pourcli.twin import store

    return store.load(twin).params.scale_class


def twin_note(name: str, container: str, material: str, pours: Iterable[tuple[str, str]]) -> str | None:
    """What of a twin fitted on (container, material) applies to other pours, or None if all are its own."""
    other = sorted({f"{c} · {m}" for c, m in pours if (c, m) != (container, material)})
    if not other:
        return None
    return (f"note: twin {name} was fitted on the {container} with {material}; pouring {', '.join(other)}, it "
            "brings its fitted motor, stream and scale, but the simulator's own lip for another container and "
            "capillary length for another material")


def given(ctx: typer.Context, *names: str) -> list[str]:
    """Those of the parameters `names` that the command line set (not left at their default)."""
    sources = {name: ctx.get_parameter_source(name) for name in names}
    return [name for name, source in sources.items() if source is not None and source.name == "COMMANDLINE"]


def flag(name: str) -> str:
    """The option of parameter `name`: "max_iterations" -> "--max-iterations"."""
    return "--" + name.replace("_", "-")


PLOT_FORMATS = (".png", ".pdf", ".svg")


def check_plot_path(path: Path, formats: tuple[str, ...] = PLOT_FORMATS) -> None:
    """Bad input unless the plot can be written there: a known image format, in a writable folder."""
    if path.suffix.lower() not in formats:
        raise BadInput(f"--plot {path}: the file must end in {', '.join(formats)}")
    folder = path.parent
    if not folder.is_dir():
        why = "is a file, not a folder" if folder.exists() else "does not exist"
        raise BadInput(f"--plot {path}: {folder} {why}")
    if path.is_dir() or not os.access(folder, os.W_OK):
        raise BadInput(f"--plot {path}: cannot write there")
