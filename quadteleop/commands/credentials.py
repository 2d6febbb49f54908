"""`quadteleop credentials`: a setup's credentials file (a user and password per role)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
    UsageError,
)

if TYPE_CHECKING:
    pass


def run(args: argparse.Namespace) -> int:
    from channel.security import CREDENTIALS_FILE, create_credentials

    target = args.dir / CREDENTIALS_FILE
    if target.exists():
        raise UsageError(f"{target}: already exists (it is never overwritten)")
    args.dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = create_credentials(args.dir)
    print(
        f"wrote {path} (one user and password per role; readable by you only): give it to "
        "every process of the setup with --auth",
        file=sys.stderr,
    )
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`credentials DIR`."""
    cr = sub.add_parser(
        "credentials",
        help="make a credentials file for a setup (user/password per role)",
        description="Write DIR/credentials: a random user name and password per role, readable "
        "by its owner only; processes on several machines join one setup with --auth FILE.",
    )
    cr.add_argument("dir", type=Path, metavar="DIR")
    cr.set_defaults(handler=run)
