"""What every validated configuration file (rig, campaign) shares: the strict pydantic base and
the translation of a pydantic error into one `InputError` line in the user's terms.

A message names the file, the dotted key (list items counted from 1), the value found when there
is one, and what was expected. Pydantic's own wording is kept where it already says that
("Input should be greater than 0"), its internals (model and validator names, "Value error, ")
are dropped.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from calib import InputError


class Strict(BaseModel):
    """A configuration table: unknown keys are errors, a value must have the type the key takes
    (strict: no `"20"` for 20, no `true` for 1, no `"yes"` for true; an integer is a float),
    values are immutable once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


_TYPE_TAGS = {"str", "int", "float", "bool", "dict", "list", "none", "literal"}


def dotted_key(loc: tuple[Any, ...]) -> str:
    """`("devices", "lvdt", "settings")` -> `devices.lvdt.settings`; list items count from 1."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part + 1}]"
        elif (
            str(part).endswith("Spec")
            or str(part).startswith("function-")
            or str(part) in _TYPE_TAGS
            or str(part).startswith(("dict[", "list[", "tuple["))
        ):
            continue  # a union member's type or model name, a validator's name: pydantic's
        else:
            out += ("." if out else "") + str(part)
    return out


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def describe(exc: ValidationError, prefix: str = "") -> tuple[str, str]:
    """(key, message) of the first error of a pydantic validation, for one line to the user.

    A validator that knows a more precise key starts its message with `KEY: `, where KEY
    begins with one of the model's top-level field names; that key is used instead.
    """
    err = exc.errors(include_url=False)[0]
    key = dotted_key(tuple(err["loc"]))
    msg = str(err["msg"]).removeprefix("Value error, ").removeprefix("Assertion failed, ")
    head, sep, rest = msg.partition(": ")
    msg = re.sub(r"a valid dictionary or instance of \w+", "a table", msg)
    msg = msg.replace("Input should be a valid dictionary", "Input should be a table")
    if sep and " " not in head and head.split(".")[0].split("[")[0].isidentifier():
        key, msg = (f"{key}.{head}" if key else head), rest
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    elif err["type"] == "missing":
        msg = "missing (required)"
    elif (
        "input" in err
        and not isinstance(err["input"], dict | list)
        and err["type"]
        not in (
            "value_error",
            "assertion_error",
        )
    ):
        msg = f"{msg}, got {_shown(err['input'])}"
    if prefix:
        key = f"{prefix}.{key}" if key else prefix
    return key or "(top level)", msg


def input_error(exc: ValidationError, path: str | Path, prefix: str = "") -> InputError:
    """The `InputError` that tells `exc` as one line naming `path` and the key."""
    key, msg = describe(exc, prefix)
    return InputError(str(path), key, msg)
