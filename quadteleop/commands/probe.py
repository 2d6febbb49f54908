"""`quadteleop probe`: a real zenoh link measured into a trace channel profile (probe/prober.py,
channel/echo.py, link/traces.py; README.md, "Measuring a real link")."""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadteleop.commands.common import (
    P,
    UsageError,
)
from quadteleop.jsonsafe import dumps

if TYPE_CHECKING:
    pass


def _fmt_delays(d: dict[str, float]) -> str:
    if math.isnan(d["mean"]):
        return "none measured"
    return (
        f"mean {d['mean']:.2f}, std {d['std']:.2f}, p50 {d['p50']:.2f}, p99 {d['p99']:.2f}, "
        f"max {d['max']:.2f} ms"
    )


def _print_summary(s: dict[str, Any]) -> None:
    f, r = s["forward"], s["return"]
    err = sys.stderr
    print(
        f"probe: {s['sent']} pings at {s['rate_hz']:g} Hz over {s['duration_s']:.1f} s, "
        f"{s['answers']} answers from the {s['echo'] or 'no'} echo; one-way delay by "
        f"{s['method']}",
        file=err,
    )
    for name, d in (("forward", f), ("return", r)):
        print(
            f"  {name:7s}: loss {d['loss_rate']:.2%} ({d['lost']:.0f} of {d['samples']:.0f}) in "
            f"{d['bursts']:.0f} bursts (mean {d['burst_mean']:.1f}, max {d['burst_max']:.0f}), "
            f"reordered {d['reordered']:.0f}; delay {_fmt_delays(d['delay_ms'])}",
            file=err,
        )
    rtt = s["rtt_ms"]
    if not math.isnan(rtt["p50"]):
        print(
            f"  round trip: p50 {rtt['p50']:.2f}, p99 {rtt['p99']:.2f}, max {rtt['max']:.2f} ms",
            file=err,
        )
    for w in s["warnings"]:
        print(f"  warning: {w}", file=err)


class _Given(argparse.Action):
    """Stores the value and notes that it was given."""

    def __call__(self, parser: Any, ns: argparse.Namespace, values: Any, opt: Any = None) -> None:
        setattr(ns, self.dest, values)
        setattr(ns, f"{self.dest}_given", True)


def run(args: argparse.Namespace) -> int:
    from channel.echo import ECHO_PEER, MAX_PROBE_DURATION_S, MAX_PROBE_RATE_HZ, Echo
    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import TransportError, open_session, transport_config_from_args
    from link.profiles import load_profile
    from link.traces import write_trace_profile
    from probe.prober import analyse, probe_pings, run_probe

    if args.emulate is not None and not args.serve:
        raise UsageError("--emulate is --serve's: the echo emulates the link")
    if not (math.isfinite(args.rate) and 0.0 < args.rate <= MAX_PROBE_RATE_HZ):
        raise UsageError(f"--rate must lie in (0, {MAX_PROBE_RATE_HZ:g}] Hz, got {args.rate:g}")
    if args.serve:
        if args.out is not None or args.synchronised_clocks:
            raise UsageError(
                "--serve only answers: --out and --synchronised-clocks are the prober's"
            )
        if args.emulate is not None:
            try:
                load_profile(args.emulate)  # a bad profile: one line, before joining
            except ValueError as exc:
                raise UsageError(f"--emulate: {exc}") from None
        if args.duration_given and not (
            math.isfinite(args.duration) and 0.0 < args.duration <= 366 * 86400.0
        ):
            raise UsageError(f"--duration must lie in (0, 1 year] s, got {args.duration:g}")
    else:
        if not (math.isfinite(args.duration) and 0.0 < args.duration <= MAX_PROBE_DURATION_S):
            raise UsageError(
                f"--duration must lie in (0, {MAX_PROBE_DURATION_S:g}] s, got {args.duration:g}"
            )
        if not (math.isfinite(args.drain) and 0.0 <= args.drain <= 60.0):
            raise UsageError(f"--drain must lie in [0, 60] s, got {args.drain:g}")
        try:
            probe_pings(args.rate, args.duration, "--rate x --duration")
        except ValueError as exc:
            raise UsageError(f"{exc}: lower one of them") from None
        if args.out is not None:
            if args.out.suffix != ".toml":
                raise UsageError(f"--out {args.out}: a profile file must end in .toml")
            folder = args.out.parent if str(args.out.parent) else Path(".")
            if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
                raise UsageError(f"--out {args.out}: {folder} is not a folder this user can write")
            for p in (args.out, args.out.with_suffix(".csv")):
                if p.exists() and not args.force:
                    raise UsageError(f"--out: {p} already exists (--force to overwrite)")
    cfg = transport_config_from_args(args, Role.ECHO if args.serve else Role.PROBE)
    try:
        session = open_session(cfg)
    except TransportError as exc:
        raise UsageError(str(exc)) from None
    try:
        keys = cfg.keys
        if args.serve:
            stop = threading.Event()
            stop_on_signals(stop)
            emulate = None if args.emulate is None else load_profile(args.emulate)
            echo = Echo(session, keys.probe_ping, keys.probe_pong, ECHO_PEER, emulate, args.seed)
            print(
                f"probe: answering pings on {keys.probe_ping} (Ctrl-C to stop)",
                file=sys.stderr,
                flush=True,
            )
            stop.wait(args.duration if args.duration_given else None)
            echo.close()
            print(
                f"probe: answered {echo.answered} pings ({echo.rejects.total} refused)",
                file=sys.stderr,
            )
            return 0

        def progress(done: float) -> None:
            print(
                f"\rprobe: {done:4.0%} of {args.duration:g} s", end="", file=sys.stderr, flush=True
            )

        pong_keys = {
            "peer": [keys.probe_pong],
            "relay": [keys.relay_pong],
            "any": [keys.probe_pong, keys.relay_pong],
        }[args.echo]
        log = run_probe(
            session,
            keys.probe_ping,
            pong_keys,
            args.rate,
            args.duration,
            args.drain,
            args.echo,
            progress if not args.json else None,
        )
        if not args.json:
            print(file=sys.stderr)
    finally:
        session.close()
    if not log.replies:
        raise UsageError(
            "no answer came back: start `quadteleop probe --serve` (or the relay, "
            "--echo relay) on the same --prefix"
        )
    report = analyse(log, args.synchronised_clocks, args.direction)
    s = report.summary
    if args.json:
        print(dumps(s))
    else:
        _print_summary(s)
    if args.out is not None:
        f = s[args.direction]
        desc = (
            f"measured by quadteleop probe: {s['direction']} direction, {s['sent']} samples "
            f"at {s['rate_hz']:g} Hz, loss {f['loss_rate']:.2%}, delay "
            f"{_fmt_delays(f['delay_ms'])} ({s['method']})"
        )
        toml, csv = write_trace_profile(
            args.out, report.records, description=desc, force=args.force
        )
        print(f"wrote {toml} and {csv}: replay it with --channel {toml}", file=sys.stderr)
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`probe`."""
    from channel.transport import add_transport_args

    pr = sub.add_parser(
        "probe",
        help="measure a real zenoh link into a trace channel profile",
        description="Ping an echo (`quadteleop probe --serve` on the other machine, or the "
        "channel relay with --echo relay) at a fixed rate; report one-way delay, loss, bursts "
        "and reordering per direction, and with --out write a trace profile that virtual time "
        "replays (sim teleop --channel FILE.toml).",
    )
    pr.add_argument("--serve", action="store_true", help="answer pings (run this on the far side)")
    pr.add_argument(
        "--rate",
        type=float,
        default=500.0,
        metavar="HZ",
        help="pings per second (default 500, the rate of q and y)",
    )
    pr.add_argument(
        "--duration",
        type=float,
        default=30.0,
        metavar="S",
        action=_Given,
        help="how long to ping (default 30 s; with --serve, stop after S s)",
    )
    pr.add_argument(
        "--drain",
        type=float,
        default=2.0,
        metavar="S",
        help="wait this long for the last answers (default 2 s)",
    )
    pr.add_argument(
        "--echo",
        choices=("any", "peer", "relay"),
        default="any",
        help="which echo to follow: a probe --serve peer, the relay, or the first "
        "that answers (default)",
    )
    pr.add_argument(
        "--synchronised-clocks",
        action="store_true",
        help="the two machines' wall clocks agree (PTP, good NTP): one-way delays "
        "from the clocks, each direction its own, instead of half the round trip",
    )
    pr.add_argument(
        "--direction",
        choices=("forward", "return"),
        default="forward",
        help="the direction the profile replays (default forward: to the echo)",
    )
    pr.add_argument(
        "--out",
        type=Path,
        metavar="FILE.toml",
        help="write the trace profile here (and its records beside it, .csv)",
    )
    pr.add_argument("--force", action="store_true", help="overwrite --out's files")
    pr.add_argument(
        "--emulate",
        metavar="PROFILE",
        help="with --serve: answer as if the link were this channel profile (to try the probe "
        "on one machine, or check it against a known link)",
    )
    pr.add_argument("--seed", type=int, default=0, help="with --emulate: the profile's draws")
    pr.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    pr.set_defaults(duration_given=False)
    add_transport_args(pr)
    pr.set_defaults(handler=run)
