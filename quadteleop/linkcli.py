"""`quadteleop probe`, `quadteleop import-trace` and `quadteleop credentials`: real links into
trace channel profiles (probe/prober.py, channel/echo.py, link/traces.py; README.md, "Measuring
a real link")."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
from pathlib import Path
from typing import Any, TypeVar

P = TypeVar("P", bound=argparse.ArgumentParser)


class LinkError(ValueError):
    """A bad option or input of these commands (one line, printed by quadteleop.cli.main)."""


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


def _cmd_probe(args: argparse.Namespace) -> int:
    from channel.echo import ECHO_PEER, MAX_PROBE_DURATION_S, MAX_PROBE_RATE_HZ, Echo
    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import TransportError, open_session, transport_config_from_args
    from link.profiles import load_profile
    from link.traces import write_trace_profile
    from probe.prober import analyse, probe_pings, run_probe
    from quadteleop.jsonsafe import dumps

    if args.emulate is not None and not args.serve:
        raise LinkError("--emulate is --serve's: the echo emulates the link")
    if not (math.isfinite(args.rate) and 0.0 < args.rate <= MAX_PROBE_RATE_HZ):
        raise LinkError(f"--rate must lie in (0, {MAX_PROBE_RATE_HZ:g}] Hz, got {args.rate:g}")
    if args.serve:
        if args.out is not None or args.synchronised_clocks:
            raise LinkError(
                "--serve only answers: --out and --synchronised-clocks are the prober's"
            )
        if args.emulate is not None:
            try:
                load_profile(args.emulate)  # a bad profile: one line, before joining
            except ValueError as exc:
                raise LinkError(f"--emulate: {exc}") from None
        if args.duration_given and not (
            math.isfinite(args.duration) and 0.0 < args.duration <= 366 * 86400.0
        ):
            raise LinkError(f"--duration must lie in (0, 1 year] s, got {args.duration:g}")
    else:
        if not (math.isfinite(args.duration) and 0.0 < args.duration <= MAX_PROBE_DURATION_S):
            raise LinkError(
                f"--duration must lie in (0, {MAX_PROBE_DURATION_S:g}] s, got {args.duration:g}"
            )
        if not (math.isfinite(args.drain) and 0.0 <= args.drain <= 60.0):
            raise LinkError(f"--drain must lie in [0, 60] s, got {args.drain:g}")
        try:
            probe_pings(args.rate, args.duration, "--rate x --duration")
        except ValueError as exc:
            raise LinkError(f"{exc}: lower one of them") from None
        if args.out is not None:
            if args.out.suffix != ".toml":
                raise LinkError(f"--out {args.out}: a profile file must end in .toml")
            folder = args.out.parent if str(args.out.parent) else Path(".")
            if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
                raise LinkError(f"--out {args.out}: {folder} is not a folder this user can write")
            for p in (args.out, args.out.with_suffix(".csv")):
                if p.exists() and not args.force:
                    raise LinkError(f"--out: {p} already exists (--force to overwrite)")
    cfg = transport_config_from_args(args, Role.ECHO if args.serve else Role.PROBE)
    try:
        session = open_session(cfg)
    except TransportError as exc:
        raise LinkError(str(exc)) from None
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
        raise LinkError(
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


def _cmd_import_trace(args: argparse.Namespace) -> int:
    from link.impairment import read_trace_records
    from link.profiles import MAX_COLUMN, MAX_DELAY_MS, MAX_NAME_CHARS, is_profile_name
    from link.traces import mahimahi_records, read_mahimahi, write_trace_profile

    if args.out.suffix != ".toml":
        raise LinkError(f"--out {args.out}: a profile file must end in .toml")
    if not 0 <= args.column <= MAX_COLUMN:
        raise LinkError(f"--column must lie in [0, {MAX_COLUMN}], got {args.column}")
    if args.name is not None and not is_profile_name(args.name):
        raise LinkError(f"--name must be 1 to {MAX_NAME_CHARS} printable characters")
    if args.format == "delays":
        for opt in ("rate", "packet_bytes", "queue_packets", "base_delay_ms", "duration"):
            if getattr(args, opt) is not None:
                raise LinkError(f"--{opt.replace('_', '-')} applies to --format mahimahi only")
        records = list(read_trace_records(args.file, args.column, MAX_DELAY_MS))
        what = f"delay trace {args.file.name}"
    else:
        if args.column != 0:
            raise LinkError("--column applies to --format delays only")
        opportunities = read_mahimahi(args.file)
        records = mahimahi_records(
            opportunities,
            500.0 if args.rate is None else args.rate,
            args.duration,
            100 if args.packet_bytes is None else args.packet_bytes,
            args.queue_packets,
            0.0 if args.base_delay_ms is None else args.base_delay_ms,
        )
        what = (
            f"Mahimahi trace {args.file.name} ({len(opportunities)} opportunities per "
            f"{opportunities[-1]} ms)"
        )
    delivered = [r for r in records if r is not None]
    lost = len(records) - len(delivered)
    mean = sum(delivered) / len(delivered) if delivered else math.nan
    desc = (
        f"imported from the {what}: {len(records)} samples, {lost} lost, mean delay {mean:.2f} ms"
    )
    toml, csv = write_trace_profile(args.out, records, args.name, desc, force=args.force)
    print(f"wrote {toml} and {csv}: {desc}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "profile": str(toml),
                    "records": str(csv),
                    "samples": len(records),
                    "lost": lost,
                    "delay_mean_ms": mean,
                }
            )
        )
    return 0


def _cmd_credentials(args: argparse.Namespace) -> int:
    from channel.security import CREDENTIALS_FILE, create_credentials

    target = args.dir / CREDENTIALS_FILE
    if target.exists():
        raise LinkError(f"{target}: already exists (it is never overwritten)")
    args.dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = create_credentials(args.dir)
    print(
        f"wrote {path} (one user and password per role; readable by you only): give it to "
        "every process of the setup with --auth",
        file=sys.stderr,
    )
    return 0


class _Given(argparse.Action):
    """Stores the value and notes that it was given."""

    def __call__(self, parser: Any, ns: argparse.Namespace, values: Any, opt: Any = None) -> None:
        setattr(ns, self.dest, values)
        setattr(ns, f"{self.dest}_given", True)


def add_link_parsers(sub: argparse._SubParsersAction[P]) -> None:
    """Add `probe`, `import-trace` and `credentials` to `sub`."""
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
    pr.set_defaults(handler=_cmd_probe)

    it = sub.add_parser(
        "import-trace",
        help="turn a delay trace or a Mahimahi trace into a trace channel profile",
        description="Import a plain delay trace (one delay per line, ms; 'lost' or '-' for a "
        "lost sample) or a Mahimahi packet-delivery trace (mm-link: one integer ms per "
        "1500-byte delivery opportunity) as a trace channel profile.",
    )
    it.add_argument("file", type=Path, metavar="FILE")
    it.add_argument("--format", choices=("delays", "mahimahi"), default="delays")
    it.add_argument("--column", type=int, default=0, help="delays: the field to read (0-based)")
    it.add_argument(
        "--rate", type=float, metavar="HZ", help="mahimahi: the stream's sample rate (default 500)"
    )
    it.add_argument(
        "--packet-bytes",
        type=int,
        metavar="B",
        help="mahimahi: bytes per sample on the link, at most 1504 (default 100)",
    )
    it.add_argument(
        "--queue-packets",
        type=int,
        metavar="N",
        help="mahimahi: a drop-tail queue of N packets (default unbounded)",
    )
    it.add_argument(
        "--base-delay-ms",
        type=float,
        metavar="MS",
        help="mahimahi: a fixed one-way delay added (mm-delay; default 0)",
    )
    it.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="mahimahi: how long a stream (default one period of the trace, at least 60 s)",
    )
    it.add_argument("--name", help="the profile's name (default the --out file's stem)")
    it.add_argument("--out", type=Path, required=True, metavar="FILE.toml")
    it.add_argument("--force", action="store_true", help="overwrite --out's files")
    it.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    it.set_defaults(handler=_cmd_import_trace)

    cr = sub.add_parser(
        "credentials",
        help="make a credentials file for a setup (user/password per role)",
        description="Write DIR/credentials: a random user name and password per role, readable "
        "by its owner only; processes on several machines join one setup with --auth FILE.",
    )
    cr.add_argument("dir", type=Path, metavar="DIR")
    cr.set_defaults(handler=_cmd_credentials)
