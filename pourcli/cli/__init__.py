"""The `pour` command: a thin Typer app over the core workflows.

Each module registers one group of commands. `main` turns every expected error into one line
on stderr: exit code 2 for bad input (usage errors included), 1 for a failed operation.
"""

from __future__ import annotations

import logging
import sys

import typer

from pourcli.cli import evaluation, export, gssp, hardware, library, record, run, train, trials, twin, view
from pourcli.errors import BadInput
from pourcli.live import JobFailed
from pourcli.rig.base import RigFault

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Teach a robot to pour accurately: record, train, run, practice (GSSP), evaluate.",
)
for module in (run, record, train, evaluation, gssp, view, library, trials, export, hardware, twin):
    module.register(app)


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(format="pour: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    try:
        # Outside standalone mode a command's `typer.Exit(n)` comes back as the return value.
        code = app(args=argv, prog_name="pour", standalone_mode=False)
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
