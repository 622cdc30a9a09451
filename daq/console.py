"""The rich console the commands print through.

rich handles a closed stdout itself by raising `SystemExit(1)`; a command whose reader stopped
early (`daq identify RUN.h5 | head -1`) must exit 0, so this console raises `BrokenPipeError`
instead and leaves the exit status to the error boundary.
"""

from __future__ import annotations

from rich.console import Console


class DaqConsole(Console):
    """A rich Console whose closed pipe reaches the error boundary as `BrokenPipeError`."""

    def on_broken_pipe(self) -> None:
        raise BrokenPipeError()


def make_console(min_width: int = 100) -> DaqConsole:
    """A console at least `min_width` columns wide (tables stay readable in a pipe)."""
    return DaqConsole(highlight=False, width=max(Console().width, min_width))
