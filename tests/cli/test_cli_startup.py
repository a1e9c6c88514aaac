"""Start-up: `pour` imports a command's module only when it runs, and the light commands stay light."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pourcli import cli

HEAVY = ("numpy", "h5py", "scipy", "torch", "numba", "textual", "matplotlib")


def test_the_listed_help_is_each_commands_own() -> None:
    for name, lazy in cli.COMMANDS.items():
        command = cli.load_commands(lazy.module)[name]
        assert command.callback is not None
        assert lazy.help == (command.help or "").split("\n\n")[0].strip(), name


def test_every_command_module_is_listed() -> None:
    modules = {p.stem for p in Path(cli.__file__).parent.glob("*.py") if "def register(" in p.read_text()}
    assert modules == {lazy.module for lazy in cli.COMMANDS.values()}
    for module in modules:
        registered = set(cli.load_commands(module))
        assert registered == {name for name, lazy in cli.COMMANDS.items() if lazy.module == module}


def imported_by(args: list[str], workspace: Path, watched: tuple[str, ...] = HEAVY) -> list[str]:
    code = (
        "import json, sys\nfrom pourcli.cli import main\n"
        f"try:\n    main({args!r})\nexcept SystemExit:\n    pass\n"
        f"print(json.dumps([m for m in {watched!r} if m in sys.modules]), file=sys.stderr)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=workspace)
    return json.loads(proc.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize("args", [["--help"], ["containers"], ["materials"], ["sessions"]])
def test_light_commands_import_no_heavy_module(args: list[str], workspace: Path) -> None:
    assert imported_by(args, workspace) == []


@pytest.mark.parametrize("args", [["containers"], ["materials"], ["sessions"], ["sessions", "--json"]])
def test_commands_of_flags_only_import_no_pydantic(args: list[str], workspace: Path) -> None:
    """typer validates a non-bool option value through pydantic (~0.1 s to import); an absent --help is one."""
    assert imported_by(args, workspace, ("pydantic",)) == []


def test_listing_and_show_from_the_index_open_no_hdf5(workspace: Path, pour_cli) -> None:
    code, out, err = pour_cli("run", "--target", "100", "--json", "--seed", "1")
    assert code == 0, err
    trial = json.loads(out)["trial"]
    assert imported_by(["sessions"], workspace) == ["numpy", "h5py"]  # the first listing reads the new trial
    assert imported_by(["sessions", "--json"], workspace) == []
    assert imported_by(["show", trial], workspace) == []
    assert imported_by(["show", trial], workspace, ("pydantic",)) == []  # a str argument: `pourcli.cli.values`


def test_a_pour_imports_no_torch_scipy_numba_or_pydantic(workspace: Path) -> None:
    imported = imported_by(["run", "--target", "100", "--json", "--seed", "1"], workspace, (*HEAVY, "pydantic"))
    assert not {"torch", "scipy", "numba", "pydantic"} & set(imported)


def test_a_mistyped_command_is_a_usage_error(pour_cli) -> None:
    code, _, err = pour_cli("ru")
    assert code == 2 and "No such command 'ru'" in err and "'run'" in err
