"""`daq sim serve RIG.toml --endpoints FILE.json`: the simulated rig behind a socketcand hub on
127.0.0.1 and a pty, named in an endpoints file while it runs.

The endpoints file is refused when it exists and names a live server (a second server would
take the first one's place), and when it exists and is anything else than a stale endpoints
file of a server that has gone, unless `--force`. It is removed on exit only if it is still the
one this server wrote.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("sim", parents=[common], help="the simulated rig")
    simsub = s.add_subparsers(dest="sim_command", required=True, metavar="SIMCOMMAND")
    s = simsub.add_parser(
        "serve", parents=[common], help="run the simulated rig behind a socketcand hub and a pty"
    )
    s.add_argument("rig", metavar="RIG.toml")
    s.add_argument(
        "--endpoints", required=True, metavar="FILE.json", help="where to publish the endpoints"
    )
    s.add_argument("--force", action="store_true", help="replace FILE.json whatever it holds")
    s.set_defaults(func=run)


def endpoints_owner(path: Path) -> int | None:
    """The pid named by an endpoints file, or None if `path` is not one."""
    from calib import InputError
    from calib.files import read_text

    try:
        doc = json.loads(read_text(path, limit=65536))
    except (InputError, ValueError):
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


def run(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import signal

    from calib import InputError
    from daq.rigfile import load_rig
    from daq.safe_write import Output, check_outputs
    from daq.simulated import serve

    out = Path(args.endpoints)
    pid = endpoints_owner(out) if out.is_file() else None
    if pid is not None and _alive(pid) and pid != os.getpid():
        raise InputError(
            str(out), "--endpoints", f"is in use by a running daq sim serve (pid {pid})"
        )
    rig_path = Path(args.rig)
    check_outputs([Output(out, "--endpoints", is_stale_endpoints)], [rig_path], force=args.force)
    rig = load_rig(rig_path)
    got: list[int] = []

    async def main() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, lambda s=sig: (got.append(s), task.cancel()))
        await serve(rig, out)

    with contextlib.suppress(asyncio.CancelledError):
        asyncio.run(main())
    return 130 if got else 0
