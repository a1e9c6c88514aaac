"""The `pour` command: a thin Typer app over the core workflows.

Each module registers one group of commands, and is imported only when one of its commands
runs (or shows its own help): `pour --help` and the listings start without numpy, scipy,
h5py or torch. `main` turns every expected error into one line on stderr: exit code 2 for bad
input (usage errors included), 1 for a failed operation.
"""

from __future__ import annotations

import importlib
import logging
import sys
from dataclasses import dataclass

import typer
from typer.core import TyperCommand, TyperGroup

from pourcli.errors import BadInput, JobFailed, RigFault


@dataclass(frozen=True)
class LazyCommand:
    module: str  # in pourcli.cli
    help: str  # the first paragraph of the command's docstring (a test keeps the two equal)


# In the order `pour --help` lists them.
COMMANDS = {
    "run": LazyCommand("run", "Pour TARGET on the rig (the simulated rig by default) and write the trial."),
    "record": LazyCommand("record", "Record human demonstrations (kind=demo trials) for training."),
    "calibrate": LazyCommand(
        "record", "Fit the scale's response to known masses (tare first), store it, optionally test drift."
    ),
    "train": LazyCommand(
        "train", "Train the peephole LSTM on SESSION... and write models/<id>/ (weights.pt, card.json)."
    ),
    "eval": LazyCommand(
        "evaluation", "Pour N times per container/material with random amounts and report mu_e, sigma_e, duration."
    ),
    "practice": LazyCommand("gssp", "Practice: pour N times with a model and log each pour as a kind=practice trial."),
    "gssp": LazyCommand("gssp", "Generalize a model to a container/material by self-supervised practicing (GSSP)."),
    "models": LazyCommand(
        "gssp", "The models and their lineage (as the paper's model-relationship figure), ranges and errors."
    ),
    "view": LazyCommand(
        "view", "Replay recorded trials in the dashboard: space play/pause, → step, n/p next/previous, q quit."
    ),
    "containers": LazyCommand("library", "List source containers with height, body diameter and capacity."),
    "materials": LazyCommand(
        "library", "List materials with density and viscosity (grains: bulk density, angle of repose)."
    ),
    "sessions": LazyCommand("trials", "List sessions and their trials."),
    "show": LazyCommand("trials", "Print a trial's summary."),
    "export": LazyCommand(
        "export", "Write every trial of SESSION into OUT (one group per trial, the trial schema unchanged)."
    ),
    "twin": LazyCommand("twin", "Digital twins: the simulated rig fitted to your own rig's pours."),
    "ports": LazyCommand(
        "hardware", "List serial ports with their USB descriptions (and the FTDI latency timer where there is one)."
    ),
    "doctor": LazyCommand(
        "hardware", "Connect to the motor and the scale, measure them, and say what to fix. The motor stays limp."
    ),
}


def load_commands(module: str) -> dict[str, typer.core.TyperCommand]:
    """The click commands that `pourcli.cli.<module>` registers, by name."""
    sub = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    importlib.import_module(f"pourcli.cli.{module}").register(sub)
    return dict(typer.main.get_group(sub).commands)


class LazyGroup(TyperGroup):
    """Lists every command from `COMMANDS`; imports a command's module when it is resolved to run."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for name, lazy in COMMANDS.items():
            # A stand-in that only shows in the listing; commands registered on `app` itself stay.
            self.commands.setdefault(name, TyperCommand(name, help=lazy.help, short_help=lazy.help))

    def resolve_command(self, ctx, args):
        name = args[0] if args else None
        if name in COMMANDS and getattr(self.commands.get(name), "callback", None) is None:
            self.commands.update(load_commands(COMMANDS[name].module))
        return super().resolve_command(ctx, args)


app = typer.Typer(
    cls=LazyGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Teach a robot to pour accurately: record, train, run, practice (GSSP), evaluate.",
)


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(format="pour: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    try:
        # Outside standalone mode a command's `typer.Exit(n)` comes back as the return value.
        code = typer.main.get_group(app).main(args=argv, prog_name="pour", standalone_mode=False)
        if isinstance(code, int) and code:
            sys.exit(code)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("pour: interrupted", file=sys.stderr)
        sys.exit(130)
    except BadInput as e:
        print(f"pour: error: {e}", file=sys.stderr)
        sys.exit(2)
    except JobFailed as e:  # a pour run in a child process (behind the dashboard) failed
        print(f"pour: fault: {e}", file=sys.stderr)
        sys.exit(1)
    except RigFault as e:  # a device failed before or outside a pour (during one, the trial records it)
        print(f"pour: fault: {e}" + (f" — {e.hint}" if e.hint else ""), file=sys.stderr)
        sys.exit(1)
    except typer.TyperException as e:  # usage errors (exit code 2) and other CLI errors
        ctx = getattr(e, "ctx", None)
        command = ctx.command_path if ctx is not None else "pour"
        print(f"{command}: error: {e.format_message()}", file=sys.stderr)
        sys.exit(e.exit_code)
