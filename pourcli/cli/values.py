"""Plain option and argument values, checked without pydantic.

typer checks every value that is not a bool through a pydantic `TypeAdapter`, built on first
use; importing pydantic and building the adapters is ~0.15 s of a command's start, more than
the rest of `pour show`. `check_plain_values` gives each single str, int or float parameter a
check that takes the plainly valid values itself: any str as it is, a plain decimal integer or
number within the parameter's bounds, a default of the exact type. Those are exactly what
pydantic makes of them (`tests/cli/test_cli_values.py` compares the two). Anything else (a
typo, `1e3`, a value out of range, a list) goes to typer's own check, so every value typer would
refuse is refused with typer's message. A number option also refuses what typer would take but no
option of `pour` means: `inf` and `nan` (a replay at infinite speed, a pour with no timeout).
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

from typer import BadParameter
from typer._coercion import TypeDescriptor, build_runtime_param
from typer.core import TyperArgument, TyperOption

if TYPE_CHECKING:
    from typer._click import Command, Context, Parameter

# Subsets of what pydantic reads as an int or a float (it also takes "+5", " 5", "1_000", "1e3",
# "inf"), short enough that int() and float() give exactly its value.
_INT = re.compile(r"-?(?:0|[1-9][0-9]{0,17})")
_FLOAT = re.compile(r"-?(?:0|[1-9][0-9]{0,14})(?:\.[0-9]{1,15})?")


class PlainValues:
    """One parameter's check: plain values here; the rest through typer's, built only when needed."""

    def __init__(self, descriptor: TypeDescriptor) -> None:
        self.descriptor = descriptor

    def coerce(self, value: Any, param: Parameter, ctx: Context) -> Any:
        if value is None:  # an absent value, as typer's check passes it
            return None
        plain = self.plain(value)
        if plain is not None:
            return plain
        number = build_runtime_param(self.descriptor).coerce(value, param=param, ctx=ctx)
        if isinstance(number, float) and not math.isfinite(number):
            raise BadParameter("Input should be a finite number", ctx=ctx, param=param)
        return number

    def plain(self, value: Any) -> str | int | float | None:
        """`value` checked, or None when it is not plainly valid."""
        annotation, info = self.descriptor.annotation, self.descriptor.parameter_info
        if annotation is str:
            return value if type(value) is str else None
        if type(value) is annotation:
            number = value
        elif type(value) is str and (annotation is int and _INT.fullmatch(value)
                                     or annotation is float and _FLOAT.fullmatch(value)):
            number = annotation(value)
        else:
            return None
        if (info.min is not None and number < info.min) or (info.max is not None and number > info.max):
            return None
        return number


def check_plain_values(command: Command) -> None:
    """Give the single str, int and float parameters of `command` (and of its subcommands) a `PlainValues` check."""
    for param in command.params:
        if not isinstance(param, TyperOption | TyperArgument) or param.multiple or param.nargs != 1:
            continue
        desc = param.type_descriptor
        plain = desc.annotation in (str, int, float) and not (desc.is_choice or desc.is_path or desc.is_file)
        if plain and desc.parameter_info.parser is None and not desc.parameter_info.clamp:
            param._runtime_param = PlainValues(desc)  # typer builds its own check only if this slot is empty
    for sub in getattr(command, "commands", {}).values():
        check_plain_values(sub)
