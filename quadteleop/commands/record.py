"""`quadteleop record`: a running setup's every stream into a new MCAP file, as its monitor."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
    UsageError,
    load_scenario,
    positive,
)

if TYPE_CHECKING:
    pass


def run(args: argparse.Namespace) -> int:
    import threading

    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import transport_config_from_args
    from quadteleop.launcher import LaunchError, check_new_file, close_recorder, start_recorder

    scn = load_scenario(args.scenario)
    try:
        check_new_file(args.file, "FILE")
        transport = transport_config_from_args(args, Role.MONITOR)
        session, rec = start_recorder(transport, args.file, scn, "quadteleop record", "")
    except (LaunchError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    stop_on_signals(stop, hangup=True)  # a closed terminal finishes the file too
    print(f"recording {transport.keys.prefix}/** into {args.file}; Ctrl-C stops", file=sys.stderr)
    try:
        stop.wait(args.duration)
    finally:
        close_recorder(session, rec, lambda line: print(line, file=sys.stderr))
    return 0 if rec.failed is None else 1


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`record FILE`."""
    rc = sub.add_parser(
        "record",
        help="record a running setup's every stream into a new MCAP file",
        description="Join a running setup as its read-only monitor (--auth: the setup's "
        "credentials file) and record every stream, with send and receive times, until "
        "Ctrl-C or --duration.",
    )
    rc.add_argument("file", type=Path, metavar="FILE", help="the MCAP file to create")
    rc.add_argument("--scenario", default="paper-task", help="the setup's scenario (metadata)")
    rc.add_argument(
        "--duration", type=positive(maximum=1e6), default=None, help="stop after this, s"
    )
    from channel.transport import add_transport_args

    add_transport_args(rc)
    rc.set_defaults(handler=run)
