"""`python -m webui`: the web UI process (see webui/app.py).

    python -m webui --connect tcp/127.0.0.1:7448 --port 8080 [--world scenario.json]

The world defaults to the paper's column at the origin, start (-1.5, 0, -1) and pads at
(1.3, 1.1) and (1.3, -1.1); `--world FILE.json` reads another one, a JSON object in the
layout of `world.scenario.scenario_to_dict(Scenario)`. The UI listens on 127.0.0.1
unless `--host` says otherwise (with a warning), on exactly `--port`: a taken port is an
error, never another port.

Only the UI's own origin may use it, plus each `--allow-origin URL`. The URL needs the token
(`?token=...`, printed): $QUADTELEOP_WEBUI_TOKEN if set (so a launcher can pass it without
showing it in `ps`), else a random one; `--no-token` drops it, on loopback only.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

from channel.security import Role
from channel.transport import TransportError, add_transport_args, transport_config_from_args
from webui.app import UiOptions, run_webui
from webui.options import add_ui_args
from webui.serve import WebUIError
from webui.world import DEFAULT_WORLD


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m webui",
        description="The web UI: a viser 3D scene of the vehicle and the master's stylus, "
        "a browser virtual stylus, live controls and plots.",
    )
    p.add_argument(
        "--world",
        type=Path,
        metavar="FILE.json",
        help="world to draw (a scenario as JSON; default: the paper's column and pads)",
    )
    p.add_argument(
        "--scene-hz", type=float, default=UiOptions().scene_hz, help="most scene updates per second"
    )
    add_ui_args(p)
    add_transport_args(p)
    return p


def load_world(path: Path | None) -> Mapping[str, object]:
    """The world dict of `path` (JSON), or DEFAULT_WORLD; ValueError (one line) if bad."""
    if path is None:
        return DEFAULT_WORLD
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"--world {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"--world {path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ValueError(f"--world {path}: expected a JSON object")
    return data


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    try:
        if not args.scene_hz > 0:
            raise ValueError("--scene-hz must be > 0")
        world = load_world(args.world)
        transport = transport_config_from_args(args, Role.WEBUI)
        run_webui(
            world,
            transport,
            args.host,
            args.port,
            stop,
            log,
            options=UiOptions(scene_hz=args.scene_hz),
            allow_origins=tuple(args.allow_origin),
            require_token=not args.no_token,
        )
    except (WebUIError, TransportError, ValueError) as exc:
        print(f"webui: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
