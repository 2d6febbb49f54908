"""The `quadteleop` command line: the parser built from `quadteleop.commands.COMMANDS`.

Bad input (an option, a file, a key in a file) is reported as ONE line on stderr naming it,
with exit status 2, never a traceback; every JSON printed is strict JSON (`jsonsafe`: a
metric that does not exist is null, never NaN).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from master.devices import DeviceError
from quadteleop.commands import COMMANDS
from quadteleop.commands.common import Parser, UsageError


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="quadteleop",
        description="Haptic teleoperation of a quadrotor (Ha, Zuo, Choi, Lee 2014).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"quadteleop.commands.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except UsageError as exc:
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:  # a device's gate refused a force (virtual time too)
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        # Configuration assembled from several sources (scenario, profile, endpoints).
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"quadteleop: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
