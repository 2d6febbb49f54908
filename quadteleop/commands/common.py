"""What the commands share: the one-line usage error, the option types (each check about one
flag lives in its type), the scenario and profile loaders that name the option, --method,
--out/--force/--json and the metrics' printing."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, TypeVar

from quadteleop.jsonsafe import dumps

if TYPE_CHECKING:
    from link.profiles import ChannelProfile
    from quadteleop.cosim import TeleopResult
    from sessions.recording import Recording
    from world.scenario import Scenario

MAX_SIM_DURATION_S = 3600.0  # longest simulated run of any `sim` experiment, s (= flight.py's)


MAX_SEED = 2**63 - 1  # largest |--seed| (what a recording's meta line holds)


P = TypeVar("P", bound=argparse.ArgumentParser)  # the parser class of a command's subparsers


class UsageError(Exception):
    """Bad input from the user: reported as one line, never a traceback."""


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (naming the option), exit status 2."""

    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def number(text: str, kind: Callable[[str], float] = float) -> float:
    try:
        value = kind(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"not a number: {text[:40]!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text[:40]!r}")
    return value


def positive(
    kind: Callable[[str], float] = float, maximum: float = math.inf
) -> Callable[[str], float]:
    """Type of an option that takes a finite number > 0 (and <= `maximum`)."""

    def parse(text: str) -> float:
        value = number(text, kind)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
        if value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum:g}, got {text!r}")
        return value

    return parse


def within(lo: float, hi: float, kind: Callable[[str], float] = float) -> Callable[[str], float]:
    """Type of an option that takes a number in [lo, hi]."""

    def parse(text: str) -> float:
        value = number(text, kind)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in [{lo:g}, {hi:g}], got {text[:40]!r}")
        return value

    return parse


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None
    if abs(value) > MAX_SEED:
        raise argparse.ArgumentTypeError("must be an integer of at most 63 bits")
    return value


def number_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not values or any(not math.isfinite(v) or v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers >= 0, got {text!r}")
    return values


def add_force(p: argparse.ArgumentParser, what: str) -> None:
    """--force: write over `what`."""
    p.add_argument(
        "--force", action="store_true", help=f"overwrite {what} (existing files are refused)"
    )


def refuse_existing(args: argparse.Namespace, files: Sequence[tuple[str, Path]]) -> None:
    """Refuse, in one line and before anything runs, a file the command would write over
    (each named with its option), unless --force: as import-trace and probe --out do."""
    if getattr(args, "force", False):
        return
    for option, path in files:
        if path.exists() or path.is_symlink():
            raise UsageError(f"{option}: {path} already exists (--force to overwrite)")


def teleop_figure_paths(out_dir: Path, channel: str) -> list[Path]:
    """The files `figures.teleop_figures` writes into `out_dir` for a run on `channel`."""
    tag = f"teleop_{channel}".replace("/", "_")
    return [out_dir / f"{tag}_{n}.png" for n in ("path3d", "force", "reservoir_channel")]


def teleop_outputs(args: argparse.Namespace, channel: str) -> None:
    """sim teleop's and replay's files: --out's figures, --record's recording."""
    files = [] if args.out is None else teleop_figure_paths(args.out, channel)
    record: Path | None = getattr(args, "record", None)
    refuse_existing(
        args, [("--out", f) for f in files] + ([] if record is None else [("--record", record)])
    )


def load_channel(
    name_or_path: str, where: str = "--channel", anywhere: bool = False
) -> ChannelProfile:
    from link.profiles import load_profile

    try:
        return load_profile(name_or_path, trace_anywhere=anywhere)
    except ValueError as exc:
        raise UsageError(f"{where}: {exc}") from None


def load_scenario(name_or_path: str, anywhere: bool = False) -> Scenario:
    """The scenario, decoded and composed: whatever the ticks would refuse is refused now."""
    from quadteleop.compose import compose
    from world.scenario import load_scenario, source_name

    try:
        scn = load_scenario(name_or_path, channel_anywhere=anywhere)
        compose(scn, where=source_name(name_or_path))
        return scn
    except ValueError as exc:
        raise UsageError(f"--scenario: {exc}") from None


def teleop_scenario(args: argparse.Namespace) -> Scenario:
    anywhere = getattr(args, "allow_trace_path", False)
    return with_method(load_scenario(args.scenario, anywhere), args)


def finish_teleop(
    args: argparse.Namespace,
    scn: Scenario,
    profile: ChannelProfile,
    seed: int,
    res: TeleopResult,
) -> int:
    written: list[Path] = []
    if args.out is not None:
        from quadteleop.figures import teleop_figures

        written = teleop_figures(res, scn, args.out)
    if getattr(args, "record", None) is not None:
        from sessions.recording import write_recording

        refuse_existing(args, [("--record", args.record)])  # (it may have appeared since)
        write_recording(args.record, scn, profile, seed, res.hand_record)
        written.append(args.record)
    print_metrics(res.metrics, written, args.json)
    return 0


def say_what_a_recording_lacks(path: Path, rec: Recording, channel_given: bool) -> None:
    """On stderr: what a damaged session did not give, and a channel that is not known
    (unless --channel names the one to replay)."""
    for note in rec.notes:
        print(f"{path.name}: {note}", file=sys.stderr)
    if rec.channel_unknown and not channel_given:
        print(
            f"{path.name}: the channel it ran is not known ({rec.channel_unknown}): replayed "
            "without impairment (--channel PROFILE chooses one)",
            file=sys.stderr,
        )


def add_method(p: argparse.ArgumentParser, default_help: str = "the scenario's") -> None:
    from master.methods import method_names

    p.add_argument(
        "--method",
        choices=method_names(),
        help=f"the master's passivity method (default: {default_help}); none uses y directly",
    )


def with_method(scn: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario with --method (or --no-pspm, its alias for none) applied."""
    from dataclasses import replace

    if getattr(args, "no_pspm", False):
        if getattr(args, "method", None) not in (None, "none"):
            raise UsageError(f"--no-pspm and --method {args.method} contradict each other")
        return replace(scn, master=scn.master._replace(method="none"))
    if getattr(args, "method", None) is not None:
        return replace(scn, master=scn.master._replace(method=args.method))
    return scn


def add_teleop_common(p: argparse.ArgumentParser, what: str = "--out's figures") -> None:
    p.add_argument("--out", type=Path, metavar="DIR", help="write the figures (PNG) here")
    add_force(p, what)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def print_metrics(metrics: Mapping[str, object], written: Sequence[Path], as_json: bool) -> None:
    if as_json:
        print(dumps(metrics))
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
        return
    from quadteleop.textout import shown

    width = max(len(k) for k in metrics)
    for key, value in metrics.items():
        print(f"{key:<{width}}  {shown(value)}")
    for path in written:
        print(f"wrote {path}")


def add_scenario_arg(p: argparse.ArgumentParser) -> None:
    """--scenario: a packaged scenario name or a TOML file, paper-task by default."""
    p.add_argument(
        "--scenario",
        default="paper-task",
        help="a packaged scenario name or a TOML file (default: paper-task)",
    )
