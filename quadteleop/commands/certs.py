"""`quadteleop certs`: a CA and one mutual-TLS certificate per role (quadteleop.certs)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
)

if TYPE_CHECKING:
    pass
from channel.security import Role
from quadteleop.certs import certificate_hosts, make_certs


def run(args: argparse.Namespace) -> int:
    paths = make_certs(Path(args.dir), args.host, args.days)
    hosts = ", ".join(certificate_hosts(args.host))
    print(f"wrote a CA and {len(Role)} role certificates ({hosts}) to {args.dir}:")
    for path in paths.values():
        print(f"  {path}")
    print(f"keep {paths['ca-key']} away from the machines of the setup")
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`certs DIR [--host HOST]... [--days N]`."""
    help_text = "make a CA and one mutual-TLS certificate per role (CN = the role's name)"
    p = sub.add_parser(
        "certs",
        help=help_text,
        description=help_text
        + "; every certificate is valid for localhost, 127.0.0.1, ::1 and each --host, "
        "as client and as server. Existing files are never overwritten.",
    )
    p.add_argument("dir", metavar="DIR", help="directory to write into (created 0o700)")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="host name or IP address the hub is reached by (repeatable)",
    )
    p.add_argument(
        "--days", type=int, default=365, metavar="N", help="validity in days (default 365)"
    )
    p.set_defaults(handler=run)
