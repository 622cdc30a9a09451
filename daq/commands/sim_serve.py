"""`daq sim serve RIG.toml --endpoints FILE.json`: the simulated rig behind a socketcand hub on
127.0.0.1 and a pty, named in an endpoints file while it runs.

The endpoints file is refused when it exists and names a live server (a second server would
take the first one's place), and when it exists and is anything else than a stale endpoints
file of a server that has gone, unless `--force`; it is never one of the inputs (the rig file,
its geometry file). The pty is published as a symlink `FILE.lvdt.pty` beside it, which may only
replace a symlink into /dev/pts (a previous server's), or with `--force` a regular file that is
not an input. Both are removed on exit only if they are still the ones this server made. SIGINT
and SIGTERM end the server with exit status 130.

`--owned` (how `daq run` and `daq probe` start a sim-process child): the server belongs to the
process at the other end of its standard input, a pipe. When that input ends (the owner closed
it, or died) the server stops quietly with exit status 0; SIGINT is ignored (a terminal's Ctrl-C
reaches the owner too, which then ends the server itself). SIGTERM still ends it with its line on
stderr and exit status 130: that is not how an owner stops it. Standard input that cannot be
watched (a regular file, /dev/null) is refused.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from daq.commands import args as types


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("sim", parents=[common], help="the simulated rig")
    simsub = s.add_subparsers(dest="sim_command", required=True, metavar="SIMCOMMAND")
    s = simsub.add_parser(
        "serve", parents=[common], help="run the simulated rig behind a socketcand hub and a pty"
    )
    s.add_argument("rig", type=types.path, metavar="RIG.toml")
    s.add_argument(
        "--endpoints",
        type=types.path,
        required=True,
        metavar="FILE.json",
        help="where to publish the endpoints",
    )
    s.add_argument("--force", action="store_true", help="replace FILE.json whatever it holds")
    s.add_argument(
        "--owned",
        action="store_true",
        help="stop quietly when standard input (a pipe) ends; ignore SIGINT",
    )
    s.set_defaults(func=run)


def endpoints_owner(path: Path) -> int | None:
    """The pid named by an endpoints file, or None if `path` is not one."""
    from calib import InputError
    from calib.files import load_json

    try:
        doc = load_json(path, limit=65536)
    except InputError:
        return None
    if not (isinstance(doc, dict) and {"can", "serial", "pid"} <= doc.keys()):
        return None
    pid = doc["pid"]
    return pid if isinstance(pid, int) and not isinstance(pid, bool) and pid > 0 else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_stale_endpoints(path: Path) -> bool:
    """True if `path` is the endpoints file of a server that no longer runs."""
    pid = endpoints_owner(path)
    return pid is not None and not _alive(pid)


def pty_link_path(endpoints: Path) -> Path:
    """Where the server publishes its pty: beside the endpoints file (see `daq.simulated.serve`)."""
    return endpoints.with_name(endpoints.stem + ".lvdt.pty")


def check_pty_link(link: Path, inputs: list[Path], *, force: bool) -> None:
    """Refuse a pty link path that holds anything the server may not replace."""
    import stat

    from calib.files import file_kind
    from daq.safe_write import OutputError

    option = "--endpoints (its pty link)"
    try:
        st = link.lstat()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(str(link), option, f"cannot check: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode) and os.readlink(link).startswith("/dev/pts/"):
        return  # a previous server's link
    if stat.S_ISREG(st.st_mode) and force:
        for src in inputs:
            if src.exists() and os.path.samefile(src, link):
                raise OutputError(str(link), option, "is one of this command's inputs")
        return
    what = "a symlink" if stat.S_ISLNK(st.st_mode) else file_kind(st.st_mode)
    hint = "; use --force to replace it" if stat.S_ISREG(st.st_mode) else ", refused"
    raise OutputError(str(link), option, f"exists and is {what}{hint}")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import signal

    from calib import InputError
    from daq.boundary import SignalStop
    from daq.rigfile import load_rig
    from daq.safe_write import Output, check_outputs
    from daq.simulated import serve

    out = Path(args.endpoints)
    pid = endpoints_owner(out)
    if pid is not None and _alive(pid) and pid != os.getpid():
        raise InputError(
            str(out), "--endpoints", f"is in use by a running daq sim serve (pid {pid})"
        )
    rig_path = Path(args.rig)
    rig = load_rig(rig_path)
    if rig.spec.sim.stepped:
        raise InputError(
            str(rig.path),
            "sim.speed",
            "'max' (the stepped clock) runs only in the process of daq run or daq probe; "
            "a served simulator keeps real time (give a speed factor)",
        )
    inputs = [rig_path, (rig_path.parent / rig.spec.geometry).resolve()]
    check_outputs(
        [Output(args.endpoints, "--endpoints", is_stale_endpoints)], inputs, force=args.force
    )
    check_pty_link(pty_link_path(out), inputs, force=args.force)
    stops = SignalStop((signal.SIGTERM,) if args.owned else (signal.SIGTERM, signal.SIGINT))
    if args.owned:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    async def main() -> None:
        task = stops.install()
        if args.owned:  # the owner is gone: a quiet end, status 0
            watch_owner(asyncio.get_running_loop(), task.cancel)
        await serve(rig, out)

    with contextlib.suppress(asyncio.CancelledError):
        asyncio.run(main())
    if stops.received:
        raise stops.interruption()
    return 0


def watch_owner(loop: Any, on_end: Any) -> None:
    """Call `on_end()` once standard input reaches end of file (whatever is read before is
    discarded). InputError if standard input cannot be watched by the event loop."""
    import sys

    from calib import InputError

    refused = InputError("--owned", "", "standard input must be a pipe held by the owner")
    if sys.stdin is None:
        raise refused
    fd = sys.stdin.fileno()

    def readable() -> None:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            loop.remove_reader(fd)
            on_end()

    try:
        loop.add_reader(fd, readable)
    except (PermissionError, ValueError, OSError):  # regular files and /dev/null do not poll
        raise refused from None
