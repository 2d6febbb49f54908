"""`quadteleop webui`: the web UI process (webui/app.py) of a running setup.

The token is $QUADTELEOP_WEBUI_TOKEN if set (so that a launcher can pass it without showing it
in `ps`), else a random one. Usage: README.md, "The web UI".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadteleop.commands.common import P, UsageError, load_scenario, positive


def run(args: argparse.Namespace) -> int:
    import threading

    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import TransportError, transport_config_from_args
    from quadteleop.compose import build_task_monitor
    from sessions.mcap import SessionRecording, start_session_recorder
    from webui.app import UiOptions, run_webui
    from webui.serve import WebUIError
    from world.scenario import scenario_to_dict

    # (the UI never opens its channel)
    scn = load_scenario(args.scenario, anywhere=True)
    world = scenario_to_dict(scn)
    transport = transport_config_from_args(args, Role.WEBUI)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        run_webui(
            world,
            transport,
            args.host,
            args.port,
            stop,
            log=lambda m: print(m, file=sys.stderr, flush=True),
            options=UiOptions(scene_hz=args.scene_hz),
            allow_origins=tuple(args.allow_origin),
            require_token=not args.no_token,
            task_monitor=lambda: build_task_monitor(scn),
            record_session=lambda session, keys: start_session_recorder(
                session, keys, SessionRecording(args.recordings, scn), "quadteleop webui"
            ),
        )
    except (TransportError, WebUIError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`webui`."""
    from channel.transport import add_transport_args
    from webui.options import DEFAULT_SCENE_HZ, add_ui_args

    ui = sub.add_parser(
        "webui",
        help="the viser web UI process",
        description="The web UI (viser) of a running setup: the 3D scene of the vehicle and "
        "the master's stylus, a browser virtual stylus, live controls and plots.",
    )
    ui.add_argument(
        "--scenario",
        default="paper-task",
        help="the world to draw: a packaged scenario, a TOML or JSON file (default paper-task)",
    )
    ui.add_argument(
        "--recordings",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="where the 'record session' button writes MCAP files (default ./recordings)",
    )
    ui.add_argument(
        "--scene-hz",
        type=positive(maximum=1000.0),
        default=DEFAULT_SCENE_HZ,
        metavar="HZ",
        help=f"most scene updates per second (default {DEFAULT_SCENE_HZ:g})",
    )
    add_ui_args(ui)
    add_transport_args(ui)
    ui.set_defaults(handler=run)
