"""Exceptions of the calibration core that name the file and the key at fault."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input, told in one line: the file (or other source), the key, what is wrong."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.message = message
        super().__init__(f"{source}: {key}: {message}" if key else f"{source}: {message}")


class GeometryError(InputError):
    """A geometry file or geometry value that cannot describe a mechanism."""


class IdentificationError(RuntimeError):
    """The identification could not be set up or carried out (too few postures, all singular...)."""
