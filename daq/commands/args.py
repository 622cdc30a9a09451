"""Argument types shared by the commands: each refuses a bad value with one line through
argparse (which the error boundary turns into `daq: error: ...`, exit status 2)."""

from __future__ import annotations

import argparse
import math

MAX_SEED = 2**63 - 1  # stored as an int64 attribute in run files
MAX_POSTURES = 100_000  # synthetic campaigns: about 10 s of work and 100 MiB at the bound


def seed(text: str) -> int:
    """A seed: an integer in [0, 2**63 - 1]."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must lie in [0, 2**63 - 1], got {text}")
    return value


def postures(text: str) -> int:
    """A posture count in [1, MAX_POSTURES]."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 1 <= value <= MAX_POSTURES:
        raise argparse.ArgumentTypeError(f"must lie in [1, {MAX_POSTURES}], got {text}")
    return value


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def fraction(text: str) -> float:
    """A fraction in [0, 1)."""
    value = _float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {text}")
    return value


def seconds(text: str) -> float:
    """A duration in (0, 3600] seconds."""
    value = _float(text)
    if not (math.isfinite(value) and 0.0 < value <= 3600.0):
        raise argparse.ArgumentTypeError(f"must lie in (0, 3600] seconds, got {text}")
    return value


def path(text: str) -> str:
    """A file name: not empty (an empty name would mean the current directory)."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file name, got an empty string")
    return text


def add_overrides(parser: argparse.ArgumentParser) -> None:
    """`--set KEY=VALUE` (repeatable) into `args.overrides`, for the commands that read a
    campaign."""
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a campaign key (repeatable), e.g. postures.count=20",
    )
