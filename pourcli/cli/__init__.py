"""The `pour` command: a thin Typer app over the core workflows.

Each module registers one group of commands. `main` turns every expected error into one line
on stderr: exit code 2 for bad input (usage errors included), 1 for a failed operation.
"""

from __future__ import annotations

import sys

import typer

from pourcli.cli import evaluation, export, library, run, train, trials
from pourcli.errors import BadInput

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Teach a robot to pour accurately: record, train, run, practice (GSSP), evaluate.",
)
for module in (run, train, evaluation, library, trials, export):
    module.register(app)


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="pour", standalone_mode=False)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("pour: interrupted", file=sys.stderr)
        sys.exit(130)
    except BadInput as e:
        print(f"pour: error: {e}", file=sys.stderr)
        sys.exit(2)
    except typer.TyperException as e:  # usage errors (exit code 2) and other CLI errors
        ctx = getattr(e, "ctx", None)
        command = ctx.command_path if ctx is not None else "pour"
        print(f"{command}: error: {e.format_message()}", file=sys.stderr)
        sys.exit(e.exit_code)
