"""The web UI's command-line options, importable without viser (the CLI builds its parser
for every command)."""

from __future__ import annotations

import argparse

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
DEFAULT_SCENE_HZ = 60.0  # most scene updates per second (vehicle and console)
# A launcher that stops the UI names here a file holding why (one line, e.g. "slave exited
# with code 1"), written before its SIGINT: the page then says why the setup stopped.
STOP_NOTE_ENV = "QUADTELEOP_STOP_NOTE"
STOP_NOTE_MAX = 300  # characters of the note read


def add_ui_args(parser: argparse.ArgumentParser) -> None:
    """Add --host, --port, --allow-origin and --no-token to `parser`."""
    parser.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to listen on (default {DEFAULT_HOST}: this machine only; "
        "0.0.0.0 opens the UI, behind its token, to the network)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"port to listen on (default {DEFAULT_PORT}); a taken port is an error",
    )
    parser.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="also accept pages of this origin, e.g. https://ui.lab.example (a reverse "
        "proxy), and its host as the HTTP Host; repeatable",
    )
    parser.add_argument(
        "--no-token",
        action="store_true",
        help="on loopback only: serve without the token in the URL (?token=..., printed; "
        "$QUADTELEOP_WEBUI_TOKEN if set), so that any process of any user of this machine "
        "can fly; by default the token is always required",
    )
