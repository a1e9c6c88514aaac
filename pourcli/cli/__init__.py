"""The `pour` command: a thin Typer app over the core workflows.

Each module registers one group of commands. `main` turns every expected error into one line
on stderr: exit code 2 for bad input (usage errors included), 1 for a failed operation, 130 for
Ctrl-C and 143 for SIGTERM (`pourcli.interrupts`). With `--json` a failure also prints one JSON
document on stdout, `{"error": ..., "exit_code": ...}`, so that a script never parses nothing.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Annotated

import typer

from pourcli import interrupts, sessions
from pourcli.cli import evaluation, export, gssp, hardware, library, output, record, run, train, trials, view
from pourcli.errors import BadInput, Interrupted, OperationFailed
from pourcli.live import JobFailed
from pourcli.rig.base import RigFault

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="Teach a robot to pour accurately: record, train, run, practice (GSSP), evaluate.",
)
for module in (run, record, train, evaluation, gssp, view, library, trials, export, hardware):
    module.register(app)


@app.callback()
def _root(
    outside_workspace: Annotated[bool, typer.Option(
        "--outside-workspace", help="Let --session name an absolute folder outside the workspace's sessions/ "
                                    "(it is then listed by `pour sessions` as outside).")] = False,
) -> None:
    if outside_workspace:  # an environment variable, so that a dashboard's child process sees it too
        os.environ[sessions.OUTSIDE_ENV] = "1"


def main(argv: list[str] | None = None) -> None:
    """Run one command; every way it can end is decided here, once (see `_outcome`)."""
    logging.basicConfig(format="pour: %(levelname)s: %(message)s", level=logging.WARNING, stream=sys.stderr)
    args = sys.argv[1:] if argv is None else list(argv)
    output.reset()
    with interrupts.installed():
        code, message, doc = _outcome(args)
        if code == 130:  # typer's answer to a bare KeyboardInterrupt (raised without a signal, too)
            interrupts.note("SIGINT")
        signal_code = interrupts.exit_code()
    if signal_code is not None:  # Ctrl-C or SIGTERM arrived: that decides the exit code
        code = signal_code
    if signal_code is not None and code in (130, 143) and not message and not output.printed_json():
        message = _INTERRUPTED[interrupts.received() or "SIGINT"]  # an interrupt nobody reported
    if message:
        print(message, file=sys.stderr)
    if "--json" in args and not output.printed_json():
        if signal_code is not None:
            output.print_json({**doc, "status": "interrupted", "signal": interrupts.received(), "exit_code": code,
                               "message": message.removeprefix("pour: ")})
        elif code and message:
            output.print_json({"error": message.removeprefix("pour: "), "exit_code": code})
    sys.exit(code)


_INTERRUPTED = {"SIGINT": "pour: interrupted (Ctrl-C)", "SIGTERM": "pour: terminated (SIGTERM)"}


def _outcome(args: list[str]) -> tuple[int, str, dict]:
    """(exit code, the one line to print on stderr or "", what was done) of `pour ARGS`.

    Exit codes: 0 done, 1 an operation failed, 2 bad input, 130 Ctrl-C, 143 SIGTERM.
    """
    try:
        # Outside standalone mode a command's `typer.Exit(n)` comes back as the return value.
        code = app(args=args, prog_name="pour", standalone_mode=False)
        return (code if isinstance(code, int) else 0), "", {}
    except typer.Exit as e:
        return e.exit_code, "", {}
    except Interrupted as e:  # the command kept what was done and says so
        return 130, f"pour: {e}", e.doc
    except (typer.Abort, KeyboardInterrupt):  # typer turns a bare Ctrl-C into exit code 130 already
        return 130, "", {}
    except BadInput as e:
        return 2, f"pour: error: {e}", {}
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
