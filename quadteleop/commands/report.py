"""`quadteleop report`: a recorded session's figures and per-stage latency."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
    UsageError,
    add_force,
    print_metrics,
    refuse_existing,
    teleop_figure_paths,
)

if TYPE_CHECKING:
    pass


def run(args: argparse.Namespace) -> int:
    from quadteleop.figures import teleop_figures
    from quadteleop.report import latency_figure, session_result
    from sessions.mcap import (
        hand_onsets,
        iter_topics,
        latency_breakdown,
        latency_summary,
        read_session,
    )

    try:
        log = read_session(args.file)
        res = session_result(log)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = args.out if args.out is not None else args.file.parent / f"{args.file.stem}-report"
    files = [
        *teleop_figure_paths(out, str(res.metrics["channel"])),
        out / f"{log.path.stem}_latency.png",
    ]
    refuse_existing(args, [("--out", f) for f in files])
    written = teleop_figures(res, log.scenario, out) + latency_figure(log, out)
    summary = latency_summary(latency_breakdown(log))
    metrics: dict[str, object] = dict(res.metrics)
    metrics["messages"] = dict(iter_topics(log))
    if log.skipped:
        metrics["skipped_messages"] = log.skipped
    if log.damage:
        metrics["damage"] = list(log.damage)
        for line in log.damage:
            print(f"{args.file.name}: {line}", file=sys.stderr)
    metrics["latency_ms"] = summary
    from_hand = hand_onsets(log)[1]
    metrics["motions_from"] = "hand" if from_hand else "q"
    if args.json:
        print_metrics(metrics, written, True)
        return 0
    from quadteleop.textout import shown

    print(f"{args.file}: {shown(res.metrics['duration_s'], '.1f')} s, channel "
          f"{shown(res.metrics['channel'])}, {res.metrics['goals_reached']} of "
          f"{res.metrics['goals']} goals")  # fmt: skip
    for topic, n in iter_topics(log):
        print(f"  /{topic:<16} {n:>8} messages")
    if summary:
        print(
            "per-stage latency over the operator's motions (median [p10, p90], ms):"
            if from_hand
            else "per-stage latency over the motions of q (the master replayed a recording: no "
            "hand targets, so 'hand' below is q as sent; median [p10, p90], ms):"
        )
        for name, st in summary.items():
            print(
                f"  {name:<16} {shown(st['median_ms'], '.1f'):>8}  [{shown(st['p10_ms'], '.1f')}"
                f", {shown(st['p90_ms'], '.1f')}]  ({shown(st['motions'], '.0f')} motions)"
            )
    else:
        print("no motion of the operator's hand from rest: no per-stage latency")
    for path in written:
        print(f"wrote {path}")
    return 0


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`report FILE.mcap`."""
    rep = sub.add_parser(
        "report",
        help="the figures of a session recorded in MCAP, with its latency breakdown",
        description="Read a session recorded in MCAP (run --record-mcap, record, the web "
        "UI's button) and write its teleoperation figures and its per-stage latency.",
    )
    rep.add_argument("file", type=Path, metavar="FILE.mcap")
    rep.add_argument(
        "--out", type=Path, metavar="DIR", help="figures' folder (default FILE-report beside it)"
    )
    add_force(rep, "--out's figures")
    rep.add_argument("--json", action="store_true", help="print the figures of merit as JSON")
    rep.set_defaults(handler=run)
