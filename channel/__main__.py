"""`python -m channel`: the impairing relay between master and slave (see channel/relay.py)."""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import zenoh

from channel.control import to_json
from channel.echo import ECHO_RELAY, Echo
from channel.keys import Keys
from channel.logs import Refusals
from channel.relay import Relay
from channel.scheduler import SWITCH_INTERVAL_S, stop_on_signals
from channel.security import Role
from channel.transport import (
    StreamPublisher,
    TransportError,
    add_transport_args,
    declare_status_publisher,
    declare_teleop_publisher,
    open_session,
    transport_config_from_args,
)
from channel.wire import MAX_MESSAGE_BYTES, VEC3_MESSAGE_SIZE, Reason
from link.profiles import load_profile


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m channel",
        description="Relay q (master -> slave) and y (slave -> master) through a channel "
        "profile's delay and loss, in real time.",
    )
    p.add_argument(
        "--profile",
        default="none",
        help="none, paper-35ms, paper-500ms or a profile TOML (default: none)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the impairment draws")
    p.add_argument("--duration", type=float, help="stop after S seconds")
    add_transport_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        profile = load_profile(args.profile)
        cfg = transport_config_from_args(args, Role.RELAY)
    except ValueError as exc:
        print(f"channel: error: {exc}", file=sys.stderr)
        return 2
    # zenoh's callback threads and the loop share the GIL: switch often so that a callback
    # never holds the loop for the default 5 ms.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        session = open_session(cfg)
    except (TransportError, ValueError) as exc:
        print(f"channel: error: {exc}", file=sys.stderr)
        return 2
    keys: Keys = cfg.keys
    ready = os.environ.get("QUADTELEOP_READY_FILE")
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


if __name__ == "__main__":
    sys.exit(main())
