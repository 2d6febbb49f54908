"""The `quadteleop` command line.

Bad input (an option, a file, a key in a file) is reported as ONE line on stderr naming it,
with exit status 2, never a traceback; every JSON printed is strict JSON (`jsonsafe`: a
metric that does not exist is null, never NaN).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from master.devices import DeviceError, device_kinds
from quadteleop.jsonsafe import dumps

if TYPE_CHECKING:  # imported where used, to keep the CLI's start fast
    from link.profiles import ChannelProfile
    from quadteleop.cosim import TeleopResult
    from quadteleop.sweep import SweepGrid
    from sessions.recording import Recording
    from world.scenario import Scenario

MAX_SIM_DURATION_S = 3600.0  # longest simulated run of any `sim` experiment, s (= flight.py's)
MIN_FLIGHT_RATE_HZ = 50.0  # slowest controller rate of the flights, Hz (= flight.py's)
MAX_FLIGHT_RATE_HZ = 20_000.0  # fastest, Hz
MAX_SEED = 2**63 - 1  # largest |--seed| (what a recording's meta line holds)
MAX_SWEEP_RUNS = 10_000  # largest sweep grid (methods x channels x seeds)
MAX_SWEEP_SEEDS = 10_000  # largest --seeds
MAX_JOBS = 1024  # largest --jobs


class UsageError(Exception):
    """Bad input from the user: reported as one line, never a traceback."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (naming the option), exit status 2."""

    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(text: str, kind: Callable[[str], float] = float) -> float:
    try:
        value = kind(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"not a number: {text[:40]!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text[:40]!r}")
    return value


def _positive(
    kind: Callable[[str], float] = float, maximum: float = math.inf
) -> Callable[[str], float]:
    """Type of an option that takes a finite number > 0 (and <= `maximum`)."""

    def parse(text: str) -> float:
        value = _number(text, kind)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
        if value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum:g}, got {text!r}")
        return value

    return parse


def _within(lo: float, hi: float, kind: Callable[[str], float] = float) -> Callable[[str], float]:
    """Type of an option that takes a number in [lo, hi]."""

    def parse(text: str) -> float:
        value = _number(text, kind)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in [{lo:g}, {hi:g}], got {text[:40]!r}")
        return value

    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None
    if abs(value) > MAX_SEED:
        raise argparse.ArgumentTypeError("must be an integer of at most 63 bits")
    return value


def _add_flight_parser(sub: argparse._SubParsersAction[_Parser], name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--no-adapt", action="store_true", help="freeze the mass estimate (no (11))")
    p.add_argument("--mass", type=_positive(), default=0.8, metavar="KG", help="true mass")
    p.add_argument(
        "--mass-init", type=_positive(), default=0.55, metavar="KG", help="initial mass estimate"
    )
    p.add_argument(
        "--duration",
        type=_positive(maximum=MAX_SIM_DURATION_S),
        default=30.0,
        metavar="S",
        help=f"simulated time (at most {MAX_SIM_DURATION_S:g} s)",
    )
    p.add_argument(
        "--settle",
        type=_number,
        default=10.0,
        metavar="S",
        help="metrics are taken after this time, in [0, --duration)",
    )
    p.add_argument(
        "--plant",
        choices=("mixed", "dynamic"),
        default="mixed",
        help="mixed: ideal thrust and rates (eqs. 1-2); dynamic: rate loop, motor lag",
    )
    p.add_argument(
        "--drag",
        type=_number,
        default=0.0,
        metavar="NS_PER_M",
        help="linear drag of the dynamic plant",
    )
    p.add_argument(
        "--rate",
        type=_within(MIN_FLIGHT_RATE_HZ, MAX_FLIGHT_RATE_HZ),
        default=1000.0,
        metavar="HZ",
        help=f"controller rate, in [{MIN_FLIGHT_RATE_HZ:g}, {MAX_FLIGHT_RATE_HZ:g}] Hz",
    )
    p.add_argument("--no-push", action="store_true", help="no hand pushes near 5 s and 11 s")
    p.add_argument("--seed", type=_seed, default=0, help="draws the pushes' directions and onsets")
    p.add_argument("--out", type=Path, metavar="DIR", help="write the figures (PNG) here")
    _add_force(p, "--out's figures")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(handler=_cmd_flight, experiment=name)


def _add_force(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--force", action="store_true", help=f"overwrite {what} (existing files are refused)"
    )


def _refuse_existing(args: argparse.Namespace, files: Sequence[tuple[str, Path]]) -> None:
    """Refuse, in one line and before anything runs, a file the command would write over
    (each named with its option), unless --force: as import-trace and probe --out do."""
    if getattr(args, "force", False):
        return
    for option, path in files:
        if path.exists() or path.is_symlink():
            raise UsageError(f"{option}: {path} already exists (--force to overwrite)")


def flight_figure_paths(out_dir: Path, experiment: str, adapt: bool) -> list[Path]:
    """The files `figures.flight_figures` writes into `out_dir`."""
    stem = experiment.replace("-", "_") + ("" if adapt else "_no_adapt")
    return [out_dir / f"{stem}_{n}.png" for n in ("path3d", "error_mass", "acceleration")]


def teleop_figure_paths(out_dir: Path, channel: str) -> list[Path]:
    """The files `figures.teleop_figures` writes into `out_dir` for a run on `channel`."""
    tag = f"teleop_{channel}".replace("/", "_")
    return [out_dir / f"{tag}_{n}.png" for n in ("path3d", "force", "reservoir_channel")]


def _teleop_outputs(args: argparse.Namespace, channel: str) -> None:
    """sim teleop's and replay's files: --out's figures, --record's recording."""
    files = [] if args.out is None else teleop_figure_paths(args.out, channel)
    record: Path | None = getattr(args, "record", None)
    _refuse_existing(
        args, [("--out", f) for f in files] + ([] if record is None else [("--record", record)])
    )


def _cmd_flight(args: argparse.Namespace) -> int:
    from quadteleop.flight import FlightConfig, run_flight

    if args.drag < 0:
        raise UsageError(f"--drag must be >= 0, got {args.drag}")
    if args.drag and args.plant != "dynamic":
        raise UsageError("--drag applies to --plant dynamic only")
    if not 0.0 <= args.settle < args.duration:
        raise UsageError(
            f"--settle {args.settle:g} s must lie in [0, --duration {args.duration:g} s)"
        )
    if args.out is not None:
        paths = flight_figure_paths(args.out, args.experiment, not args.no_adapt)
        _refuse_existing(args, [("--out", f) for f in paths])
    try:
        cfg = FlightConfig(
            experiment=args.experiment,
            duration_s=args.duration,
            mass_kg=args.mass,
            mass_init_kg=args.mass_init,
            adapt=not args.no_adapt,
            plant=args.plant,
            drag_Nspm=args.drag,
            seed=args.seed,
            pushes=not args.no_push,
            control_rate_hz=args.rate,
            settle_s=args.settle,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    res = run_flight(cfg)
    written: list[Path] = []
    if args.out is not None:
        from quadteleop.figures import flight_figures

        written = flight_figures(res, args.out)
    _report(res.metrics, written, args.json)
    return 0


def _load_channel(
    name_or_path: str, where: str = "--channel", anywhere: bool = False
) -> ChannelProfile:
    from link.profiles import load_profile

    try:
        return load_profile(name_or_path, trace_anywhere=anywhere)
    except ValueError as exc:
        raise UsageError(f"{where}: {exc}") from None


def _load_scenario(name_or_path: str, anywhere: bool = False) -> Scenario:
    from world.scenario import load_scenario

    try:
        return load_scenario(name_or_path, channel_anywhere=anywhere)
    except ValueError as exc:
        raise UsageError(f"--scenario: {exc}") from None


def _teleop_scenario(args: argparse.Namespace) -> Scenario:
    anywhere = getattr(args, "allow_trace_path", False)
    return _with_method(_load_scenario(args.scenario, anywhere), args)


def _finish_teleop(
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

        _refuse_existing(args, [("--record", args.record)])  # (it may have appeared since)
        write_recording(args.record, scn, profile, seed, res.hand_record)
        written.append(args.record)
    _report(res.metrics, written, args.json)
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from quadteleop.cosim import run_teleop

    scn = _teleop_scenario(args)
    limit = max(MAX_SIM_DURATION_S, scn.duration_max_s)
    if args.duration is not None and args.duration > limit:
        raise UsageError(f"--duration must be <= {limit:g} s, got {args.duration:g}")
    if args.channel is not None:
        profile = _load_channel(args.channel, anywhere=args.allow_trace_path)
    else:
        where = f"scenario {scn.name}: channel"
        profile = _load_channel(scn.channel, where, args.allow_trace_path)
    _teleop_outputs(args, profile.name)
    try:
        res = run_teleop(scn, profile, seed=args.seed, duration_s=args.duration)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return _finish_teleop(args, scn, profile, args.seed, res)


def _cmd_replay(args: argparse.Namespace) -> int:
    from quadteleop.cosim import run_teleop
    from sessions.recording import ReplayOperator, read_recording

    try:
        rec = read_recording(args.file)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _say_what_a_recording_lacks(args.file, rec, args.channel is not None)
    profile = rec.channel if args.channel is None else _load_channel(args.channel)
    seed = rec.seed if args.seed is None else args.seed
    op = ReplayOperator(rec.samples)
    scn = _with_method(rec.scenario, args)
    _teleop_outputs(args, profile.name)
    duration = min(scn.duration_max_s, op.duration_s + 1.0 / rec.operator_hz)
    res = run_teleop(scn, profile, seed=seed, operator=op, duration_s=duration)
    return _finish_teleop(args, scn, profile, seed, res)


def _say_what_a_recording_lacks(path: Path, rec: Recording, channel_given: bool) -> None:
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


def _number_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not values or any(not math.isfinite(v) or v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers >= 0, got {text!r}")
    return values


_SWEEP_AXES = ("delays", "losses", "jitters", "bursts", "duplicates")
SWEEP_FILES = ("sweep.csv", "sweep.png", "summary.md")  # what `sweep.run_sweep` writes
_SCHEDULER = re.compile(r"(tcp|tls)://[^\s/:]+(:\d{1,5})?")


def _sweep_grid(args: argparse.Namespace) -> SweepGrid:
    """The sweep's grid from its options, each error naming its option."""
    from link.profiles import MAX_DELAY_MS, load_profile
    from master.methods import method_names
    from quadteleop.sweep import SweepGrid

    if args.jitter is not None and args.jitters is not None:
        raise UsageError("--jitter and --jitters contradict each other (--jitter X is --jitters X)")
    if args.profiles is not None and args.jitter is not None:
        raise UsageError("--profiles runs the profiles as they are: drop --jitter")
    for axis in _SWEEP_AXES:
        values = getattr(args, axis)
        if values is not None and len(set(values)) != len(values):
            raise UsageError(f"--{axis} repeats a value: {','.join(f'{v:g}' for v in values)}")
    if args.scheduler is not None and not _SCHEDULER.fullmatch(args.scheduler):
        raise UsageError(f"--scheduler must be tcp://HOST:PORT (or tls://), got {args.scheduler!r}")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    # (its runs/ are reused, never written over: the same command resumes a sweep)
    _refuse_existing(args, [("--out", args.out / n) for n in SWEEP_FILES])
    if args.jitter is not None:
        if not (math.isfinite(args.jitter) and args.jitter >= 0.0):
            raise UsageError(f"--jitter must be a finite number >= 0, got {args.jitter}")
        args.jitters = [args.jitter]
    if args.profiles is not None:
        given = [f"--{a}" for a in _SWEEP_AXES if getattr(args, a) is not None]
        if given:
            raise UsageError(
                f"--profiles runs the profiles as they are: drop {', '.join(given)} (or write "
                "the variants as profile files)"
            )
        names = [n.strip() for n in args.profiles.split(",") if n.strip()]
        if not names or len(set(names)) != len(names):
            raise UsageError(
                f"--profiles must be distinct profile names or files, got {args.profiles!r}"
            )
        profiles = []
        for n in names:
            try:
                profiles.append(load_profile(n))
            except ValueError as exc:
                raise UsageError(f"--profiles: {exc}") from None
        names_seen: dict[str, str] = {}
        for given, prof in zip(names, profiles, strict=True):
            if prof.name in names_seen:
                raise UsageError(
                    f"--profiles: {names_seen[prof.name]} and {given} are both named "
                    f"{prof.name!r} (rows are told apart by name)"
                )
            names_seen[prof.name] = given
        axes: dict[str, tuple[Any, ...]] = {"profiles": tuple(profiles)}
    else:
        defaults = {"delays": [0.0, 35.0, 100.0, 250.0, 500.0], "losses": [0.0, 0.3, 0.6, 0.8],
                    "jitters": [0.1], "bursts": [0.0], "duplicates": [0.0]}  # fmt: skip
        for a in _SWEEP_AXES:
            if getattr(args, a) is None:
                setattr(args, a, defaults[a])
        if any(v > 1.0 for v in args.losses):
            raise UsageError("--losses must lie in [0, 1]")
        if any(v > 1.0 for v in args.duplicates):
            raise UsageError("--duplicates must lie in [0, 1]")
        if any(v > MAX_DELAY_MS for v in args.delays):
            raise UsageError(f"--delays must be <= {MAX_DELAY_MS:g} ms each")
        if any(0.0 < v < 1.0 or v > 1e6 for v in args.bursts):
            raise UsageError("--bursts must be 0 (independent losses) or in [1, 1e6] samples")
        axes = {"delays_ms": tuple(args.delays), "losses": tuple(args.losses),
                "jitters": tuple(args.jitters), "bursts": tuple(args.bursts),
                "duplicates": tuple(args.duplicates)}  # fmt: skip
    if not 1 <= args.seeds <= MAX_SWEEP_SEEDS:
        raise UsageError(f"--seeds must lie in [1, {MAX_SWEEP_SEEDS}], got {args.seeds}")
    if not 0 <= args.first_seed <= 2**31:
        raise UsageError(f"--first-seed must lie in [0, 2^31], got {args.first_seed}")
    methods: tuple[str, ...] | None = None
    if args.methods is not None:
        names = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in names if m not in method_names()]
        if bad or not names or len(set(names)) != len(names):
            raise UsageError(
                f"--methods must be distinct names among {', '.join(method_names())}, "
                f"got {args.methods!r}"
            )
        if args.method is not None or args.no_pspm:
            raise UsageError("--methods and --method (or --no-pspm) contradict each other")
        methods = tuple(names)
    if not 0 <= args.jobs <= MAX_JOBS:
        raise UsageError(f"--jobs must lie in [0, {MAX_JOBS}] (0: all cores), got {args.jobs}")
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    channels = 1
    for v in axes.values():
        channels *= len(v)
    runs = channels * len(seeds) * len(methods or (1,))
    if runs > MAX_SWEEP_RUNS:
        raise UsageError(f"the sweep grid is {runs} runs, more than {MAX_SWEEP_RUNS}")
    grid = SweepGrid(methods=methods or ("pspm",), seeds=seeds, **axes)
    try:
        grid.channels()
    except ValueError as exc:
        text = str(exc)
        for word, option in (("delay", "--delays"), ("jitter", "--jitters"), ("loss", "--losses"),
                             ("burst", "--bursts"), ("duplicate", "--duplicates")):  # fmt: skip
            text = text.replace(f"({word} ", f"({option} ").replace(f", {word} ", f", {option} ")
        raise UsageError(f"the sweep's {text}") from None
    return grid


def _cmd_sweep(args: argparse.Namespace) -> int:
    from quadteleop.sweep import default_jobs, run_sweep

    grid = _sweep_grid(args)
    scn = _teleop_scenario(args)
    if args.methods is None:
        from dataclasses import replace

        grid = replace(grid, methods=(scn.master.method,))
    rows = run_sweep(grid=grid, scn=scn, jobs=args.jobs or default_jobs(), out_dir=args.out,
                     scheduler=args.scheduler)  # fmt: skip
    if args.json:
        print(dumps(rows))
    else:
        from quadteleop.sweep import has_task, summary_table

        print(summary_table(rows, has_task(scn)))
        print(
            f"wrote {args.out / 'sweep.csv'}, {args.out / 'sweep.png'} and "
            f"{args.out / 'summary.md'} ({len(rows)} runs)",
            file=sys.stderr,
        )
    return 0


def _cmd_webui(args: argparse.Namespace) -> int:
    import threading

    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import TransportError, transport_config_from_args
    from quadteleop.compose import build_task_monitor
    from sessions.mcap import SessionRecording, start_session_recorder
    from webui.app import run_webui
    from webui.serve import WebUIError
    from world.scenario import scenario_to_dict

    scn = _load_scenario(args.scenario, anywhere=True)  # (the UI never opens its channel)
    world = scenario_to_dict(scn)
    transport = transport_config_from_args(args, Role.WEBUI)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        run_webui(
            world,
            transport,
            args.host,
            args.port,
            stop,
            log=lambda m: print(m, file=sys.stderr, flush=True),
            allow_origins=tuple(args.allow_origin),
            require_token=not args.no_token,
            task_monitor=lambda: build_task_monitor(scn),
            record_session=lambda session, keys: start_session_recorder(
                session, keys, SessionRecording(args.recordings, scn), "quadteleop webui"
            ),
        )
    except (TransportError, WebUIError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    import threading

    from channel.scheduler import stop_on_signals
    from channel.security import Role
    from channel.transport import transport_config_from_args
    from quadteleop.launcher import LaunchError, check_new_file, close_recorder, start_recorder

    scn = _load_scenario(args.scenario)
    try:
        check_new_file(args.file, "FILE")
        transport = transport_config_from_args(args, Role.MONITOR)
        session, rec = start_recorder(transport, args.file, scn, "quadteleop record", "")
    except (LaunchError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    stop_on_signals(stop, hangup=True)  # a closed terminal finishes the file too
    print(f"recording {transport.keys.prefix}/** into {args.file}; Ctrl-C stops", file=sys.stderr)
    try:
        stop.wait(args.duration)
    finally:
        close_recorder(session, rec, lambda line: print(line, file=sys.stderr))
    return 0 if rec.failed is None else 1


def _cmd_report(args: argparse.Namespace) -> int:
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
    _refuse_existing(args, [("--out", f) for f in files])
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
        _report(metrics, written, True)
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


def _cmd_run(args: argparse.Namespace) -> int:
    import tempfile

    from quadteleop.launcher import RunOptions, run
    from world.scenario import scenario_to_dict

    scenario_arg, channel = args.scenario or "paper-task", args.channel
    scn = _load_scenario(scenario_arg)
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
            _say_what_a_recording_lacks(args.replay, rec, channel is not None)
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
            scn = _with_method(scn, args)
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
        return run(opt)


def _add_method(p: argparse.ArgumentParser, default_help: str = "the scenario's") -> None:
    from master.methods import method_names

    p.add_argument(
        "--method",
        choices=method_names(),
        help=f"the master's passivity method (default: {default_help}); none uses y directly",
    )


def _with_method(scn: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario with --method (or --no-pspm, its alias for none) applied."""
    from dataclasses import replace

    if getattr(args, "no_pspm", False):
        if getattr(args, "method", None) not in (None, "none"):
            raise UsageError(f"--no-pspm and --method {args.method} contradict each other")
        return replace(scn, master=scn.master._replace(method="none"))
    if getattr(args, "method", None) is not None:
        return replace(scn, master=scn.master._replace(method=args.method))
    return scn


def _add_teleop_common(p: argparse.ArgumentParser, what: str = "--out's figures") -> None:
    p.add_argument("--out", type=Path, metavar="DIR", help="write the figures (PNG) here")
    _add_force(p, what)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _report(metrics: Mapping[str, object], written: Sequence[Path], as_json: bool) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="quadteleop",
        description="Haptic teleoperation of a quadrotor (Ha, Zuo, Choi, Lee 2014).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim = sub.add_parser(
        "sim", help="simulations in virtual time", description="Simulations in virtual time."
    )
    sim_sub = sim.add_subparsers(dest="experiment_name", required=True, metavar="EXPERIMENT")
    _add_flight_parser(
        sim_sub,
        "velocity-field",
        "Sec. 5.1: adaptive velocity-field following of a circular limit cycle",
    )
    _add_flight_parser(
        sim_sub, "trajectory", "Sec. 5.2: adaptive backstepping tracking of a timed circle"
    )
    tp = sim_sub.add_parser(
        "teleop",
        help="Sec. 5.3: the teleoperation task in virtual time",
        description="Sec. 5.3: master (2 kHz), impaired channel and slave (1 kHz) in one "
        "deterministic virtual-time loop, flown by a scripted operator.",
    )
    tp.add_argument(
        "--scenario",
        default="paper-task",
        help="a packaged scenario name or a TOML file (default: paper-task)",
    )
    tp.add_argument(
        "--channel",
        metavar="PROFILE",
        help="none, paper-35ms, paper-500ms or a TOML file (default: the scenario's)",
    )
    tp.add_argument("--seed", type=_seed, default=0, help="channel seed")
    tp.add_argument(
        "--duration",
        type=_positive(),
        metavar="S",
        help="stop after S simulated seconds (default: when the task is done; at most "
        f"{MAX_SIM_DURATION_S:g} s or the scenario's duration_max_s)",
    )
    _add_method(tp)
    tp.add_argument(
        "--no-pspm",
        action="store_true",
        help="the same as --method none: the feedback y directly (no passivity; for comparison)",
    )
    tp.add_argument(
        "--record", type=Path, metavar="FILE", help="record the operator's hand targets to FILE"
    )
    tp.add_argument(
        "--allow-trace-path",
        action="store_true",
        help="let the scenario's channel file and the profile's trace files be anywhere "
        "(default: only in the folder of the file that names them)",
    )
    _add_teleop_common(tp, "--record's file and --out's figures")
    tp.set_defaults(handler=_cmd_teleop)

    rp = sub.add_parser(
        "replay",
        help="replay a recorded operator in virtual time",
        description="Replay a recorded operator (see sessions/recording.py "
        "for the file format) in virtual time.",
    )
    rp.add_argument("file", type=Path, metavar="FILE")
    rp.add_argument("--channel", metavar="PROFILE", help="override the recorded channel")
    rp.add_argument("--seed", type=_seed, help="override the recorded seed")
    _add_method(rp, "the recording's")
    rp.add_argument("--no-pspm", action="store_true", help="the same as --method none")
    _add_teleop_common(rp)
    rp.set_defaults(handler=_cmd_replay)

    sw = sub.add_parser(
        "sweep",
        help="the task over a grid of channels, passivity methods and seeds, in parallel",
        description="Run the teleoperation task over a grid of channels (delay, jitter, loss, "
        "bursts, duplicates; or profiles), passivity methods and seeds, on a dask cluster "
        "(a local one by default); write sweep.csv, sweep.png and summary.md and print the "
        "summary.",
    )
    sw.add_argument("--scenario", default="paper-task")
    sw.add_argument(
        "--delays",
        type=_number_list,
        metavar="MS,MS,...",
        help="mean one-way delays, ms (default 0,35,100,250,500)",
    )
    sw.add_argument(
        "--losses",
        type=_number_list,
        metavar="P,P,...",
        help="loss rates, in [0, 1] (default 0,0.3,0.6,0.8)",
    )
    sw.add_argument(
        "--jitters",
        type=_number_list,
        metavar="J,J,...",
        help="delay standard deviations as fractions of the mean (default 0.1)",
    )
    sw.add_argument("--jitter", type=_number, help="the same as --jitters with one value")
    sw.add_argument(
        "--bursts",
        type=_number_list,
        metavar="B,B,...",
        help="mean loss burst lengths, samples: 0 independent losses (default), "
        ">= 1 Gilbert-Elliott bursts",
    )
    sw.add_argument(
        "--duplicates",
        type=_number_list,
        metavar="P,P,...",
        help="duplicate probabilities, in [0, 1] (default 0)",
    )
    sw.add_argument(
        "--profiles",
        metavar="LIST",
        help="packaged profiles or .toml files, run as they are, instead of the "
        "parametric axes above, e.g. paper-35ms,paper-500ms,bursty-35ms",
    )
    sw.add_argument("--seeds", type=int, default=1, help="seeds per grid point")
    sw.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    sw.add_argument("--jobs", type=int, default=0, help="worker processes (default 0: all cores)")
    _add_method(sw)
    sw.add_argument("--no-pspm", action="store_true", help="the same as --method none")
    sw.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on this dask.distributed cluster (default: a local one, all cores)",
    )
    sw.add_argument(
        "--methods",
        metavar="LIST",
        help="compare passivity methods on the same channel draws, e.g. none,pspm,tdpa",
    )
    sw.add_argument(
        "--out",
        type=Path,
        default=Path("out/sweep"),
        metavar="DIR",
        help="where sweep.csv, sweep.png and summary.md go (default out/sweep); its runs/ "
        "holds the finished runs, which the same command reuses",
    )
    _add_force(sw, "--out's sweep.csv, sweep.png and summary.md")
    sw.add_argument("--json", action="store_true", help="print the rows as JSON")
    sw.set_defaults(handler=_cmd_sweep)

    run = sub.add_parser(
        "run",
        help="start relay, slave, master and web UI; print the URL",
        description="Start the channel relay, the slave, the master and the web UI as child "
        "processes on this machine, supervise them, and stop all on Ctrl-C.",
    )
    run.add_argument(
        "--scenario",
        default=None,
        help="a packaged scenario or a TOML file (default: paper-task, or the replay's own)",
    )
    run.add_argument(
        "--channel",
        metavar="PROFILE",
        help="channel profile (default: the scenario's, or the replay's own)",
    )
    run.add_argument("--seed", type=int, default=None, help="channel seed (default 0)")
    kinds = device_kinds()
    run.add_argument(
        "--device",
        choices=tuple(kinds),
        default="stylus",
        help="; ".join(f"{k.name}: {k.summary}" for k in kinds.values()),
    )
    run.add_argument("--replay", type=Path, metavar="FILE", help="replay a recorded operator")
    run.add_argument(
        "--headless",
        action="store_true",
        help="no web UI; with --replay, print the run's JSON metrics at the end",
    )
    run.add_argument(
        "--host",
        default="127.0.0.1",
        help="web UI address (default 127.0.0.1; anything else exposes it)",
    )
    run.add_argument("--port", type=int, default=8080, help="web UI port (default 8080)")
    run.add_argument(
        "--zenoh-port",
        type=int,
        default=7448,
        help="loopback port of the relay, the setup's zenoh hub (default 7448)",
    )
    run.add_argument("--prefix", default="quadteleop/default", help="zenoh key prefix")
    run.add_argument("--rt", action="store_true", help="real-time scheduling where permitted")
    run.add_argument(
        "--recordings",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="where the master writes recordings made from the web UI (default ./recordings)",
    )
    run.add_argument(
        "--auth",
        type=Path,
        metavar="FILE",
        help="use this credentials file (made by `quadteleop credentials DIR`, one user and "
        "password per role, readable by its owner only) instead of a fresh one per run, e.g. "
        "to attach another process to the setup",
    )
    run.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="a further web origin the UI accepts websocket connections from (repeatable)",
    )
    run.add_argument(
        "--record-mcap",
        type=Path,
        metavar="FILE",
        help="record every stream of the session, with send and receive times, into this new "
        "MCAP file (quadteleop report FILE, quadteleop replay FILE, Foxglove)",
    )
    _add_method(run)
    run.set_defaults(handler=_cmd_run)

    rc = sub.add_parser(
        "record",
        help="record a running setup's every stream into a new MCAP file",
        description="Join a running setup as its read-only monitor (--auth: the setup's "
        "credentials file) and record every stream, with send and receive times, until "
        "Ctrl-C or --duration.",
    )
    rc.add_argument("file", type=Path, metavar="FILE", help="the MCAP file to create")
    rc.add_argument("--scenario", default="paper-task", help="the setup's scenario (metadata)")
    rc.add_argument(
        "--duration", type=_positive(maximum=1e6), default=None, help="stop after this, s"
    )
    from channel.transport import add_transport_args

    add_transport_args(rc)
    rc.set_defaults(handler=_cmd_record)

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
    _add_force(rep, "--out's figures")
    rep.add_argument("--json", action="store_true", help="print the figures of merit as JSON")
    rep.set_defaults(handler=_cmd_report)

    from quadteleop.processes import add_process_parsers

    add_process_parsers(sub)
    from quadteleop.certs import add_certs_parser

    add_certs_parser(sub)
    from quadteleop.linkcli import add_link_parsers

    add_link_parsers(sub)
    ui = sub.add_parser(
        "webui",
        help="the viser web UI process",
        description="The web UI (viser) of a running setup.",
    )
    ui.add_argument("--scenario", default="paper-task")
    ui.add_argument(
        "--recordings",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="where the 'record session' button writes MCAP files (default ./recordings)",
    )
    from channel.transport import add_transport_args
    from webui.options import add_ui_args

    add_ui_args(ui)

    add_transport_args(ui)
    ui.set_defaults(handler=_cmd_webui)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if hasattr(args, "process"):
            process: Callable[[argparse.Namespace, Scenario], int] = args.process
            # A process given --channel, or without one (the slave), never opens the
            # scenario's channel file: its folder rule is for those that do.
            explicit = getattr(args, "channel", None) is not None or not hasattr(args, "channel")
            return process(args, _load_scenario(args.scenario, explicit))
        handler: Callable[[argparse.Namespace], int] = args.handler
        return handler(args)
    except UsageError as exc:
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:  # a device's gate refused a force (virtual time too)
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        # Configuration assembled from several sources (scenario, profile, endpoints).
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"quadteleop: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
