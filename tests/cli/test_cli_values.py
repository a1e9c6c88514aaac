"""The plain-value check (`pourcli.cli.values`) takes what typer's pydantic check gives, and passes on the rest."""

from __future__ import annotations

import math

import pytest
from typer._coercion import build_runtime_param

from pourcli import cli
from pourcli.cli.values import PlainValues

VALUES = ["150", "-5", "0", "-0", "007", "1.5", ".5", "5.", "1e3", "1_000", " 5", "+5", "inf", "nan", "abc", "",
          "0.1000000000000000055511151231257827", "1" * 20, "12345678901234567890.5", "0.19", "30", "30.5",
          0, 30, 30.0, 1.0, True, None]


def params() -> dict[str, object]:
    """Parameters of real commands, by 'command.name': a float, an int, and ones with bounds."""
    run, doctor, train = cli.load_commands("run")["run"], cli.load_commands("hardware")["doctor"], \
        cli.load_commands("train")["train"]
    chosen = {"run.target": run, "run.seed": run, "run.timeout": run, "run.container": run, "doctor.seconds": doctor,
              "train.epochs": train}
    return {key: next(p for p in command.params if p.name == key.split(".")[1]) for key, command in chosen.items()}


def typers_own(param, value):
    """What typer's own (pydantic) check makes of `value`, or its error message."""
    try:
        return build_runtime_param(param.type_descriptor).coerce(value, param=param, ctx=None)
    except Exception as e:  # noqa: BLE001 - the message is what is compared
        return f"error: {e}"


@pytest.mark.parametrize("key", list(params()))
def test_plain_values_are_what_typer_makes_of_them(key: str) -> None:
    param = params()[key]
    assert isinstance(param.get_runtime_param(), PlainValues), key
    taken = 0
    for value in VALUES:
        plain = PlainValues(param.type_descriptor).plain(value) if value is not None else None
        if plain is None:
            continue
        taken += 1
        own = typers_own(param, value)
        assert type(plain) is type(own) and repr(plain) == repr(own), (key, value, plain, own)  # -0.0 stays -0.0
    assert taken >= 3, key


@pytest.mark.parametrize("key", list(params()))
def test_the_rest_gets_typers_check_and_message(key: str) -> None:
    param = params()[key]
    check = param.get_runtime_param()
    for value in VALUES:
        own = typers_own(param, value)
        if isinstance(own, float) and not math.isfinite(own):
            own = "error: Input should be a finite number"  # what typer takes but pour refuses
        assert repr(_outcome(check, param, value)) == repr(own), (key, value)


def _outcome(check, param, value):
    try:
        return check.coerce(value, param=param, ctx=None)
    except Exception as e:  # noqa: BLE001
        return f"error: {e}"


def test_a_value_error_is_typers_message(pour_cli) -> None:
    code, _, err = pour_cli("run", "--target", "abc")
    assert code == 2
    assert err.strip() == ("pour run: error: Invalid value for '--target': "
                           "Input should be a valid number, unable to parse string as a number")
    code, _, err = pour_cli("run", "--target", "100", "--timeout", "0.5")
    assert code == 2 and "Invalid value for '--timeout': Input should be greater than or equal to 1" in err


@pytest.mark.parametrize("args", [("view", "x", "--speed", "inf"), ("run", "--target", "nan"),
                                  ("run", "--target", "100", "--initial", "inf"), ("run", "--target", "-inf")])
def test_an_infinite_or_nan_number_is_refused_in_one_line(pour_cli, args) -> None:
    code, out, err = pour_cli(*args)
    assert code == 2 and out == ""
    assert err.strip().endswith("Input should be a finite number") and err.count("\n") == 1
