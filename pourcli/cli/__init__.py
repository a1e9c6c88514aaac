"""The `pour` command: a thin Typer app over the core workflows.

Each module registers one group of commands, and is imported only when one of its commands runs
(or shows its own help): `pour --help` and the listings start without numpy, scipy, h5py or
torch, and plain option values are checked without pydantic (`values`). Help is click's plain
layout (`rich_markup_mode=None`): typer's rich help imports markdown, syntax highlighting and
tracebacks (~110 modules, a third of `pour --help`'s CPU time) for panels. `main` turns every
expected error into one line on stderr: exit code 2 for bad input (usage errors included), 1
for a failed operation, 130 for Ctrl-C, 143 for SIGTERM and 129 for SIGHUP (`pourcli.interrupts`). With
`--json` a failure also prints one JSON document on stdout, `{"error": ..., "exit_code": ...}`,
so that a script never parses nothing.
"""

from __future__ import annotations

import importlib
import logging
import os
import sys
from dataclasses import dataclass
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

from pourcli import interrupts
from pourcli.cli import output
from pourcli.cli.values import check_plain_values
from pourcli.errors import BadInput, Interrupted, JobFailed, OperationFailed, PourFailed, RigFault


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
    sub = typer.Typer(add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)
    importlib.import_module(f"pourcli.cli.{module}").register(sub)
    commands = dict(typer.main.get_group(sub).commands)
    for command in commands.values():
        check_plain_values(command)  # no pydantic for the plain values (`pourcli.cli.values`)
    return commands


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
        name, command, rest = super().resolve_command(ctx, args)
        if command is not None:
            _flag_help(command.get_help_option(ctx))  # the one the command's own context will use
            _check_given_once(command, rest)
        return name, command, rest

    def get_help_option(self, ctx):
        return _flag_help(super().get_help_option(ctx))


def _check_given_once(command: TyperCommand, args: list[str]) -> None:
    """Bad input when an option of one value is given twice with different values, or a flag with
    its opposite (`--store --no-store`): click keeps the last silently, and `--rig sim --rig
    hardware` would move a real motor."""
    options = [param for param in command.params if param.param_type_name == "option"]
    single = {opt: param.name for param in options if not param.multiple and not param.is_flag and param.nargs == 1
              for opt in param.opts}
    sides = {opt: (param.name, side) for param in options if param.is_flag and param.secondary_opts
             for side, opts in enumerate((param.opts, param.secondary_opts)) for opt in opts}
    given: dict[str | None, str] = {}
    flags: dict[str | None, str] = {}
    k = 0
    while k < len(args) and args[k] != "--":
        option, has_value, value = args[k].partition("=")
        k += 1
        if option in sides:
            name, side = sides[option]
            if flags.setdefault(name, option) != option and sides[flags[name]][1] != side:
                raise BadInput(f"{flags[name]} and {option} are both given: give one")
        if option not in single:
            continue
        if not has_value:
            value, k = (args[k] if k < len(args) else ""), k + 1  # (the value, never read as an option)
        if single[option] in given and given[single[option]] != value:
            raise BadInput(f"{option} is given twice ({given[single[option]]!r} and {value!r}): give it once")
        given[single[option]] = value


def _flag_help(option: typer.core.TyperOption | None) -> typer.core.TyperOption | None:
    """Let an absent --help read False rather than None.

    typer coerces every option value that is not already a bool through a pydantic validator,
    and an absent --help is None: a command whose options are all flags (`pour sessions`,
    `pour containers`) would import pydantic for it alone, ~0.1 s of a 0.3 s start.
    """
    if option is not None and option.default is None:
        option.default = False
    return option


app = typer.Typer(
    cls=LazyGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Teach a robot to pour accurately: record, train, run, practice (GSSP), evaluate.",
)


@app.callback()
def _root(
    outside_workspace: Annotated[bool, typer.Option(
        "--outside-workspace", help="Let --session name an absolute folder outside the workspace's sessions/ "
                                    "(it is then listed by `pour sessions` as outside).")] = False,
) -> None:
    if outside_workspace:  # an environment variable, so that a dashboard's child process sees it too
        from pourcli.sessions import OUTSIDE_ENV

        os.environ[OUTSIDE_ENV] = "1"


def _standard_streams_open() -> None:
    """A closed stdin, stdout or stderr is /dev/null: else the next file opened (a trial) takes its
    number and a print lands in it, and Python's own stream is None, which printing fails on."""
    for fd, name in ((0, "stdin"), (1, "stdout"), (2, "stderr")):
        try:
            os.fstat(fd)
        except OSError:
            devnull = os.open(os.devnull, os.O_RDONLY if fd == 0 else os.O_WRONLY)
            if devnull != fd:
                os.dup2(devnull, fd)
                os.close(devnull)
            setattr(sys, name, open(fd, "r" if fd == 0 else "w", closefd=False))  # noqa: SIM115 (for the process)


def main(argv: list[str] | None = None) -> None:
    """Run one command; every way it can end is decided here, once (see `_outcome`)."""
    _standard_streams_open()
    logging.basicConfig(format="pour: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    args = sys.argv[1:] if argv is None else list(argv)
    output.reset()
    with interrupts.installed():
        code, message, doc = _outcome(args)
        if code == 130:  # typer's answer to a bare KeyboardInterrupt (raised without a signal, too)
            interrupts.note("SIGINT")
        signal_code = interrupts.exit_code()
    if signal_code is not None:  # Ctrl-C, SIGTERM or SIGHUP arrived: that decides the exit code
        code = signal_code
    if signal_code is not None and code in interrupts.EXIT_CODES.values() and not message:  # nobody reported it
        message = f"pour: {interrupts.MESSAGES[interrupts.received() or 'SIGINT']}"
    if message:  # one line, whatever a name or a library's text held (the JSON keeps the text)
        print(message.replace("\r", "\\r").replace("\n", "\\n"), file=sys.stderr)
    if any(a == "--json" or a.startswith("--json=") for a in args) and not output.printed_json():
        if signal_code is not None:
            output.print_json({**doc, "status": "interrupted", "signal": interrupts.received(), "exit_code": code,
                               "message": message.removeprefix("pour: ")})
        elif code and message:
            output.print_json({"error": message.removeprefix("pour: ").removeprefix("error: "), "exit_code": code})
    sys.exit(code)



def _outcome(args: list[str]) -> tuple[int, str, dict]:
    """(exit code, the one line to print on stderr or "", what was done) of `pour ARGS`.

    Exit codes: 0 done, 1 an operation failed, 2 bad input, 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP.
    """
    try:
        # Outside standalone mode a command's `typer.Exit(n)` comes back as the return value.
        code = typer.main.get_group(app).main(args=args, prog_name="pour", standalone_mode=False)
        return (code if isinstance(code, int) else 0), "", {}
    except typer.Exit as e:
        return e.exit_code, "", {}
    except Interrupted as e:  # the command kept what was done and says so
        return 130, f"pour: {e}", e.doc
    except (typer.Abort, KeyboardInterrupt):  # typer turns a bare Ctrl-C into exit code 130 already
        return 130, "", {}
    except BadInput as e:
        return 2, f"pour: error: {e}", {}
    except PourFailed as e:  # the pour's result was printed; this is why it failed
        return 1, f"pour: {e}", {}
    except JobFailed as e:  # a pour run in a child process (behind the dashboard) failed
        return 1, f"pour: fault: {e}", {}
    except RigFault as e:  # a device failed before or outside a pour (during one, the trial records it)
        return 1, f"pour: fault: {e}" + (f" — {e.hint}" if e.hint else ""), {}
    except OperationFailed as e:
        return 1, f"pour: error: {e}", {}
    except OSError as e:  # a file or folder that cannot be read or written: what and where
        where = f": {e.filename}" if e.filename else ""
        return 1, f"pour: error: {e.strerror or e}{where}", {}
    except typer.TyperException as e:  # usage errors (exit code 2) and other CLI errors
        ctx = getattr(e, "ctx", None)
        command = ctx.command_path if ctx is not None else "pour"
        return e.exit_code, f"{command}: error: {e.format_message()}", {}
