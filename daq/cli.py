"""The `daq` command line: parses the arguments and dispatches to `daq.commands`, inside the one
error boundary (`daq.boundary`).

Exit status: 0 done, 1 an internal error (a bug: please report it), 2 bad input (one line on
stderr naming the file and key), 3 a fault stopped the command (data kept), 130 interrupted by
SIGINT or SIGTERM (`entry` is the program's quick way out). BLAS runs single-threaded unless
OPENBLAS_NUM_THREADS (or OMP_NUM_THREADS) says otherwise: the problems here are small and threads
cost more than they give.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import atexit
import contextlib
import importlib
import logging
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

from calib.errors import InputError
from daq.boundary import EXIT_INTERRUPTED, install_sigterm, run_command
from daq.commands import COMMANDS

log = logging.getLogger("daq")


class UsageError(InputError):
    """A command line argparse refused."""


class Parser(argparse.ArgumentParser):
    """argparse with its errors raised, so that the boundary prints them as one line."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, "", f"{message} (see: {self.prog} --help)")


def build_parser() -> Parser:
    common = Parser(add_help=False)
    common.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=argparse.SUPPRESS,
        help="more log output (-vv for debug and tracebacks)",
    )
    common.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=argparse.SUPPRESS,
        help="print only results and errors",
    )
    p = Parser(
        prog="daq",
        description="hexdaq: acquisition and calibration of parallel robots",
        parents=[common],
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"daq.commands.{name}").register(sub, common)
    return p


def _verbosity(argv: Sequence[str]) -> int:
    """-v count from the raw arguments, for errors raised before parsing has finished."""
    n = 0
    for a in argv:
        if a == "--verbose":
            n += 1
        elif a.startswith("-") and not a.startswith("--") and set(a[1:]) == {"v"}:
            n += len(a) - 1
    return n


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    install_sigterm()
    state: dict[str, int] = {"verbose": _verbosity(argv)}

    def call() -> int:
        args = build_parser().parse_args(argv)
        args.verbose = getattr(args, "verbose", 0)
        args.quiet = getattr(args, "quiet", False)
        state["verbose"] = args.verbose
        level = (
            logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING
        )
        logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
        return int(args.func(args))

    return run_command(call, verbose=state["verbose"])


def entry() -> NoReturn:
    """The `daq` program: `main()`, then an exit that skips the interpreter's teardown of its
    modules (a few hundred milliseconds once numpy, scipy and h5py are loaded, more on a busy
    machine), so that a command stopped by SIGINT or SIGTERM ends at once. The exit handlers
    still run and stdout and stderr are flushed; a second signal during the exit is ignored."""
    try:
        status = main()
    except KeyboardInterrupt:  # between the boundary and here
        status = EXIT_INTERRUPTED
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(Exception):
        atexit._run_exitfuncs()  # logging's flush, multiprocessing's and h5py's clean-up
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


if __name__ == "__main__":
    entry()
