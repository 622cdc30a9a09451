"""`--set KEY=VALUE`: overrides of a configuration document, applied before validation.

The value is read as a TOML value (`20`, `5.0`, `true`, `"text"`, `[1, 2]`), else taken as a
string (`sim-process`); the dotted key names the table path, created where missing, so that the
same validation that reads the file tells an unknown key or a wrong value.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Iterable, MutableMapping
from typing import Any

from calib.errors import InputError

_KEY = re.compile(r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*$")


@dataclasses.dataclass(frozen=True)
class Override:
    """One `--set`: the dotted key, the value it sets, the text it came from."""

    key: str
    value: Any
    text: str

    @property
    def parts(self) -> list[str]:
        return self.key.split(".")


def parse_override(text: str) -> Override:
    """`KEY=VALUE` -> Override; a malformed one is bad input naming `--set`."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not _KEY.match(key):
        raise InputError(
            "--set", text, "expected KEY=VALUE with a dotted key, e.g. postures.count=20"
        )
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return Override(key, value, text)


def apply_overrides(
    doc: MutableMapping[str, Any], overrides: Iterable[Override], strip: int = 0
) -> None:
    """Set every override in `doc` (in place), its first `strip` key parts left out."""
    for ov in overrides:
        parts = ov.parts[strip:]
        node: Any = doc
        for i, part in enumerate(parts[:-1]):
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, MutableMapping):
                where = ".".join(ov.parts[: strip + i + 1])
                raise InputError("--set", ov.key, f"{where} is {node!r}, not a table")
        node[parts[-1]] = ov.value


def blame(key: str, overrides: Iterable[Override], prefix: str = "") -> str:
    """` (set by --set K=V)` when an override set `key` (or a table around it), else ``."""
    full = f"{prefix}.{key}" if prefix else key
    for ov in overrides:
        if full == ov.key or full.startswith(ov.key + ".") or ov.key.startswith(full + "."):
            return f" (set by --set {ov.text})"
    return ""
