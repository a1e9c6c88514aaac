"""`pour ports` and `pour doctor`: find the rig's serial ports and check every device on them."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from pourcli.cli.output import print_json, stderr, stdout
from pourcli.errors import OperationFailed
from pourcli.rig.config import RigConfigError, default_config_path, load_rig_config
from pourcli.rig.hardware.doctor import run_doctor
from pourcli.rig.hardware.ports import list_serial_ports

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document.")]
ConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", help="Rig configuration TOML (default: $POUR_RIG_CONFIG or ~/.config/pourcli/rig.toml)."),
]
STATUS_STYLE = {"ok": "[green]ok  [/]", "warn": "[yellow]warn[/]", "fail": "[red]FAIL[/]"}


def ports(json: JsonOpt = False) -> None:
    """List serial ports with their USB descriptions (and the FTDI latency timer where there is one)."""
    found = list_serial_ports()
    if json:
        print_json({"ports": [p.as_dict() for p in found]})
        return
    if not found:
        stderr.print("no serial ports found: is the USB adapter plugged in (and are you in the dialout group)?")
        return
    table = Table("port", "description", "USB id", "serial", "latency timer", title="Serial ports")
    for p in found:
        latency = "" if p.latency_timer_ms is None else f"{p.latency_timer_ms} ms"
        table.add_row(p.device, p.description or p.product, p.vid_pid, p.serial_number, latency)
    stdout.print(table)


def doctor(
    config: ConfigOpt = None,
    json: JsonOpt = False,
    seconds: Annotated[float, typer.Option("--seconds", min=0.2, max=30.0, help="How long to sample the scale.")] = 1.0,
) -> None:
    """Connect to the motor and the scale, measure them, and say what to fix. The motor stays limp."""
    rig_config = load_rig_config(config)  # RigConfigError is BadInput: one line, exit code 2 (cli.main)
    if config is None and rig_config.path is None:
        raise RigConfigError(f"no rig configuration at {default_config_path()} (pass --config FILE)")
    report = run_doctor(rig_config, scale_seconds=seconds)
    failed = [c for c in report.checks if c.status == "fail"]
    # A failure is said as every command's is: one line on stderr, and "error" and "exit_code" in --json.
    error = f"{len(failed)} check(s) failed: " + "; ".join(f"{c.device}: {c.message}" for c in failed)
    if json:
        print_json(report.as_dict() | ({"error": error, "exit_code": 1} if not report.ok else {}))
    else:
        stdout.print(f"rig configuration: {escape(report.config_path)}")
        for c in report.checks:
            stdout.print(f"  {STATUS_STYLE[c.status]}  {c.device:<12} {escape(c.message)}", soft_wrap=True)
            if c.fix:
                stdout.print(f"        {'':<12} [dim]fix:[/] {escape(c.fix)}", soft_wrap=True)
    if not report.ok:
        raise OperationFailed(error)


def register(app: typer.Typer) -> None:
    app.command("ports")(ports)
    app.command("doctor")(doctor)
