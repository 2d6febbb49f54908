"""`quadteleop import-trace`: a delay trace or a Mahimahi trace as a trace channel profile."""

from __future__ import annotations

import argparse
import json
import math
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
    from link.impairment import read_trace_records
    from link.profiles import MAX_COLUMN, MAX_DELAY_MS, MAX_NAME_CHARS, is_profile_name
    from link.traces import mahimahi_records, read_mahimahi, write_trace_profile

    if args.out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: a profile file must end in .toml")
    if not 0 <= args.column <= MAX_COLUMN:
        raise UsageError(f"--column must lie in [0, {MAX_COLUMN}], got {args.column}")
    if args.name is not None and not is_profile_name(args.name):
        raise UsageError(f"--name must be 1 to {MAX_NAME_CHARS} printable characters")
    if args.format == "delays":
        for opt in ("rate", "packet_bytes", "queue_packets", "base_delay_ms", "duration"):
            if getattr(args, opt) is not None:
                raise UsageError(f"--{opt.replace('_', '-')} applies to --format mahimahi only")
        records = list(read_trace_records(args.file, args.column, MAX_DELAY_MS))
        what = f"delay trace {args.file.name}"
    else:
        if args.column != 0:
            raise UsageError("--column applies to --format delays only")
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


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`import-trace FILE --out FILE.toml`."""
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
    it.set_defaults(handler=run)
