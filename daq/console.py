"""The rich console the commands print through, and how a name from the user or a file is shown.

rich handles a closed stdout itself by raising `SystemExit(1)`; a command whose reader stopped
early (`daq identify RUN.h5 | head -1`) must exit 0, so this console raises `BrokenPipeError`
instead and leaves the exit status to the error boundary. Markup is off: a file name such as
`a[/b].json` is text, not a style.
"""

from __future__ import annotations

from rich.console import Console

from daq.boundary import one_line


class DaqConsole(Console):
    """A rich Console whose closed pipe reaches the error boundary as `BrokenPipeError`."""

    def on_broken_pipe(self) -> None:
        raise BrokenPipeError()


def make_console(min_width: int = 100) -> DaqConsole:
    """A console at least `min_width` columns wide (tables stay readable in a pipe)."""
    return DaqConsole(highlight=False, markup=False, width=max(Console().width, min_width))


def shown(value: object, limit: int = 200) -> str:
    """`value` as one printable line: control characters and bytes that are not UTF-8 (a file
    name's surrogate escapes) escaped, cut to `limit` characters."""
    text = one_line(str(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."
