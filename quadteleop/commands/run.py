"""`quadteleop run`: relay, slave, master and web UI as supervised children
(quadteleop.launcher)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
    UsageError,
    add_method,
    load_scenario,
    say_what_a_recording_lacks,
    with_method,
)

if TYPE_CHECKING:
    pass


def run(args: argparse.Namespace) -> int:
    import tempfile

    from quadteleop.launcher import RunOptions
    from quadteleop.launcher import run as launch
    from world.scenario import scenario_to_dict

    scenario_arg, channel = args.scenario or "paper-task", args.channel
    scn = load_scenario(scenario_arg)
    seed = args.seed if args.seed is not None else 0
    replay: Path | None = None  # what the master replays
    replay_length_s = math.nan
    with tempfile.TemporaryDirectory(prefix="quadteleop-run-") as tmp:
        if args.replay is not None:
            from sessions.recording import read_recording

            try:
                rec = read_recording(args.replay)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            say_what_a_recording_lacks(args.replay, rec, channel is not None)
            # The recording carries its run: the children get it through files.
            if args.scenario is None:
                scn = rec.scenario
                scenario_arg = str(Path(tmp) / "scenario.json")
                Path(scenario_arg).write_text(json.dumps(scenario_to_dict(scn)))
            if channel is None:
                channel = str(Path(tmp) / "channel.toml")
                Path(channel).write_text(rec.channel.to_toml())
            if args.seed is None:
                seed = rec.seed
            # The master replays CSV files: it gets the operator as read and checked here
            # (a CSV recording, or a session in MCAP with or without its suffix).
            from sessions.recording import write_recording

            replay = Path(tmp) / "replay.csv"
            write_recording(replay, rec.scenario, rec.channel, rec.seed, list(rec.samples))
            replay_length_s = rec.samples[-1][0] if rec.samples else 0.0
        elif args.headless:
            raise UsageError("--headless needs --replay FILE (no browser to fly with)")
        if args.method is not None:  # the children read the scenario from its file
            scn = with_method(scn, args)
            scenario_arg = str(Path(tmp) / "scenario-method.json")
            Path(scenario_arg).write_text(json.dumps(scenario_to_dict(scn)))
        opt = RunOptions(
            scenario_arg=scenario_arg,
            scenario=scn,
            channel=channel or scn.channel,
            seed=seed,
            zenoh_port=args.zenoh_port,
            ui_host=args.host,
            ui_port=args.port,
            headless=args.headless,
            replay=replay,
            replay_length_s=replay_length_s,
            device=args.device,
            record_mcap=args.record_mcap,
            realtime=args.rt,
            prefix=args.prefix,
            recordings=args.recordings,
            credentials=args.auth,
            allow_origins=tuple(args.allow_origin),
        )
        return launch(opt)


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`run`."""
    p = sub.add_parser(
        "run",
        help="start relay, slave, master and web UI; print the URL",
        description="Start the channel relay, the slave, the master and the web UI as child "
        "processes on this machine, supervise them, and stop all on Ctrl-C.",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="a packaged scenario or a TOML file (default: paper-task, or the replay's own)",
    )
    p.add_argument(
        "--channel",
        metavar="PROFILE",
        help="channel profile (default: the scenario's, or the replay's own)",
    )
    p.add_argument("--seed", type=int, default=None, help="channel seed (default 0)")
    from master.devices import device_kinds

    kinds = device_kinds()
    p.add_argument(
        "--device",
        choices=tuple(kinds),
        default="stylus",
        help="; ".join(f"{k.name}: {k.summary}" for k in kinds.values()),
    )
    p.add_argument("--replay", type=Path, metavar="FILE", help="replay a recorded operator")
    p.add_argument(
        "--headless",
        action="store_true",
        help="no web UI; with --replay, print the run's JSON metrics at the end",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="web UI address (default 127.0.0.1; anything else exposes it)",
    )
    p.add_argument("--port", type=int, default=8080, help="web UI port (default 8080)")
    p.add_argument(
        "--zenoh-port",
        type=int,
        default=7448,
        help="loopback port of the relay, the setup's zenoh hub (default 7448)",
    )
    p.add_argument("--prefix", default="quadteleop/default", help="zenoh key prefix")
    p.add_argument("--rt", action="store_true", help="real-time scheduling where permitted")
    p.add_argument(
        "--recordings",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="where the master writes recordings made from the web UI (default ./recordings)",
    )
    p.add_argument(
        "--auth",
        type=Path,
        metavar="FILE",
        help="use this credentials file (made by `quadteleop credentials DIR`, one user and "
        "password per role, readable by its owner only) instead of a fresh one per run, e.g. "
        "to attach another process to the setup",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="a further web origin the UI accepts websocket connections from (repeatable)",
    )
    p.add_argument(
        "--record-mcap",
        type=Path,
        metavar="FILE",
        help="record every stream of the session, with send and receive times, into this new "
        "MCAP file (quadteleop report FILE, quadteleop replay FILE, Foxglove)",
    )
    add_method(p)
    p.set_defaults(handler=run)
