"""`quadteleop replay`: a recorded operator (CSV or MCAP session) replayed in virtual time."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    P,
    UsageError,
    add_method,
    add_teleop_common,
    finish_teleop,
    load_channel,
    say_what_a_recording_lacks,
    seed,
    teleop_outputs,
    with_method,
)

if TYPE_CHECKING:
    pass


def run(args: argparse.Namespace) -> int:
    from quadteleop.cosim import run_teleop
    from sessions.recording import ReplayOperator, read_recording

    try:
        rec = read_recording(args.file)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    say_what_a_recording_lacks(args.file, rec, args.channel is not None)
    profile = rec.channel if args.channel is None else load_channel(args.channel)
    seed = rec.seed if args.seed is None else args.seed
    op = ReplayOperator(rec.samples)
    scn = with_method(rec.scenario, args)
    teleop_outputs(args, profile.name)
    duration = min(scn.duration_max_s, op.duration_s + 1.0 / rec.operator_hz)
    res = run_teleop(scn, profile, seed=seed, operator=op, duration_s=duration)
    return finish_teleop(args, scn, profile, seed, res)


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`replay FILE`."""
    rp = sub.add_parser(
        "replay",
        help="replay a recorded operator in virtual time",
        description="Replay a recorded operator (see sessions/recording.py "
        "for the file format) in virtual time.",
    )
    rp.add_argument("file", type=Path, metavar="FILE")
    rp.add_argument("--channel", metavar="PROFILE", help="override the recorded channel")
    rp.add_argument("--seed", type=seed, help="override the recorded seed")
    add_method(rp, "the recording's")
    rp.add_argument("--no-pspm", action="store_true", help="the same as --method none")
    add_teleop_common(rp)
    rp.set_defaults(handler=run)
