"""`quadteleop channel`: the impairing relay between master and slave (channel/relay.py), with a
scenario's (or a given) channel profile.

It relays q (master -> slave) and y (slave -> master) through the profile's delay and loss in
real time, answers `quadteleop probe --echo relay`, takes profile switches from the UI and
publishes its counters twice a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

from quadteleop.commands.common import P, add_scenario_arg, load_channel, load_scenario, seed


def run(args: argparse.Namespace) -> int:
    import zenoh

    from channel.control import to_json
    from channel.echo import ECHO_RELAY, Echo
    from channel.logs import Refusals
    from channel.relay import Relay
    from channel.scheduler import SWITCH_INTERVAL_S, stop_on_signals
    from channel.security import Role
    from channel.transport import (
        StreamPublisher,
        TransportError,
        declare_status_publisher,
        declare_teleop_publisher,
        open_session,
        transport_config_from_args,
    )
    from channel.wire import MAX_MESSAGE_BYTES, VEC3_MESSAGE_SIZE, Reason
    from quadteleop.commands.common import UsageError
    from quadteleop.launcher import READY_ENV

    if args.channel is not None:
        profile = load_channel(args.channel)
    else:
        scn = load_scenario(args.scenario)
        profile = load_channel(scn.channel, f"scenario {scn.name}: channel")
    cfg = transport_config_from_args(args, Role.RELAY)
    # zenoh's callback threads and the loop share the GIL: switch often so that a callback
    # never holds the loop for the default 5 ms.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        session = open_session(cfg)
    except TransportError as exc:
        raise UsageError(str(exc)) from None
    keys = cfg.keys
    ready = os.environ.get(READY_ENV)
    if ready:
        # zenoh has bound the listen port itself: tell the launcher the others may start.
        Path(ready).touch(mode=0o600)
    try:
        out = {
            keys.relay_q: declare_teleop_publisher(session, keys.relay_q),
            keys.relay_y: declare_teleop_publisher(session, keys.relay_y),
        }
        stats_pub = declare_status_publisher(session, keys.channel_stats)
        relay = Relay(profile, args.seed, lambda key, data: out[key].put(data))
        relay.start()

        def log(line: str) -> None:
            print(line, file=sys.stderr, flush=True)

        refused = Refusals("channel", log)

        def on_q(sample: zenoh.Sample) -> None:
            if len(sample.payload) > VEC3_MESSAGE_SIZE:
                relay.reject_oversized("q")
                return
            relay.offer("q", keys.relay_q, sample.payload.to_bytes(), time.monotonic())

        def on_y(sample: zenoh.Sample) -> None:
            if len(sample.payload) > VEC3_MESSAGE_SIZE:
                relay.reject_oversized("y")
                return
            relay.offer("y", keys.relay_y, sample.payload.to_bytes(), time.monotonic())

        def on_profile(sample: zenoh.Sample) -> None:
            if len(sample.payload) > MAX_MESSAGE_BYTES:
                relay.rejects.add(Reason.SIZE)
                refused("profile", "payload too large")
                return
            err = relay.handle_profile_message(sample.payload.to_bytes())
            if err:
                refused("profile", err)
            else:
                log(f"channel: profile now {relay.profile.name}")

        echo = Echo(session, keys.probe_ping, keys.relay_pong, ECHO_RELAY)  # quadteleop probe
        subs = [
            session.declare_subscriber(keys.master_q, on_q),
            session.declare_subscriber(keys.slave_y, on_y),
            session.declare_subscriber(keys.channel_profile, on_profile),
        ]
        print(f"channel: relaying with profile {profile.name}", file=sys.stderr, flush=True)
        stats = StreamPublisher(stats_pub)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.5):
            stats.put_json(to_json(relay.channel_stats(refused)))
            if t_end is not None and time.monotonic() >= t_end:
                break
        stats.put_json(to_json(relay.channel_stats(refused)))
        relay.stop()
        echo.close()
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`channel`."""
    from channel.transport import add_transport_args
    from quadteleop.commands.common import positive

    c = sub.add_parser(
        "channel",
        help="the impairing relay between master and slave",
        description="Relay q (master -> slave) and y (slave -> master) through a channel "
        "profile's delay and loss, in real time.",
    )
    add_scenario_arg(c)
    c.add_argument(
        "--channel",
        "--profile",
        dest="channel",
        metavar="PROFILE",
        help="a packaged profile (none, paper-35ms, paper-500ms, bursty-35ms, outage-demo) or a "
        "TOML file (default: the scenario's)",
    )
    c.add_argument("--seed", type=seed, default=0, help="seed of the impairment draws")
    c.add_argument("--duration", type=positive(), metavar="S", help="stop after S seconds")
    add_transport_args(c)
    c.set_defaults(handler=run)
