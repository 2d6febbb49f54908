"""`quadteleop sweep`: the task over a grid of channels, passivity methods and seeds, on dask."""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadteleop.commands.common import (
    P,
    UsageError,
    add_force,
    add_method,
    number,
    number_list,
    refuse_existing,
    teleop_scenario,
)
from quadteleop.jsonsafe import dumps

if TYPE_CHECKING:
    from quadteleop.sweep import SweepGrid
    from world.scenario import Scenario


MAX_SWEEP_RUNS = 10_000  # largest sweep grid (methods x channels x seeds)


MAX_SWEEP_SEEDS = 10_000  # largest --seeds


MAX_JOBS = 1024  # largest --jobs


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
    refuse_existing(args, [("--out", args.out / n) for n in SWEEP_FILES])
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


def _group_sizes(text: str, scn: Scenario) -> tuple[int, ...]:
    """--vehicles N,N,...: distinct sizes, each at most the scenario's vehicles."""
    have = max(1, len(scn.vehicles))
    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--vehicles must be whole numbers, got {text!r}") from None
    if not sizes or len(set(sizes)) != len(sizes) or not all(1 <= n <= have for n in sizes):
        raise UsageError(
            f"--vehicles must be distinct numbers in [1, {have}] ({scn.name}'s vehicles), "
            f"got {text!r}"
        )
    return sizes


# The group's terms a sweep may vary: option, SweepGrid field, [group] key
GROUP_OPTIONS = (
    ("--avoid-gains", "avoid_gains", "avoid_gain"),
    ("--avoid-distances", "avoid_distances_m", "avoid_distance_m"),
    ("--formation-gains", "formation_gains", "formation_gain"),
)


def _group_grid(args: argparse.Namespace, grid: SweepGrid, scn: Scenario) -> SweepGrid:
    """--vehicles and the group's terms on the grid; every group the grid would fly
    composed before any run (the avoidance condition (25g) among its checks), so that a
    point the slave would refuse is one line naming its options' values."""
    from dataclasses import replace

    from quadteleop.compose import compose
    from quadteleop.sweep import scenario_of

    if args.vehicles is not None:
        grid = replace(grid, vehicles=_group_sizes(args.vehicles, scn))
    for option, field, _ in GROUP_OPTIONS:
        values = getattr(args, field)
        if values is not None and len(values) > MAX_SWEEP_RUNS:
            raise UsageError(f"{option} has {len(values)} values, more than {MAX_SWEEP_RUNS}")
        values = getattr(args, field)
        if values is None:
            continue
        if not scn.vehicles:
            raise UsageError(f"{option}: {scn.name} flies one vehicle (no group terms to vary)")
        if len(set(values)) != len(values):
            raise UsageError(f"{option} repeats a value: {','.join(f'{v:g}' for v in values)}")
        grid = replace(grid, **{field: tuple(values)})
    # (the grid's size refused before any group is composed)
    runs = len(grid.groups()) * len(grid.seeds) * len(grid.methods) * len(grid.channels())
    if runs > MAX_SWEEP_RUNS:
        raise UsageError(f"the sweep grid is {runs} runs, more than {MAX_SWEEP_RUNS}")
    for n, terms in grid.groups():
        try:
            compose(scenario_of(scn, scn.master.method, n, terms))
        except ValueError as exc:
            given = [f"--vehicles {n}"] if args.vehicles is not None else []
            given += [
                f"{option} {v:g}"
                for (option, _, _), v in zip(GROUP_OPTIONS, terms, strict=True)
                if math.isfinite(v)
            ]
            raise UsageError(f"the sweep's group ({', '.join(given)}): {exc}") from None
    return grid


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from quadteleop.sweep import default_jobs, run_sweep

    grid = _sweep_grid(args)
    scn = teleop_scenario(args)
    if args.methods is None:
        grid = replace(grid, methods=(scn.master.method,))
    grid = _group_grid(args, grid, scn)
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


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`sweep`."""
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
        type=number_list,
        metavar="MS,MS,...",
        help="mean one-way delays, ms (default 0,35,100,250,500)",
    )
    sw.add_argument(
        "--losses",
        type=number_list,
        metavar="P,P,...",
        help="loss rates, in [0, 1] (default 0,0.3,0.6,0.8)",
    )
    sw.add_argument(
        "--jitters",
        type=number_list,
        metavar="J,J,...",
        help="delay standard deviations as fractions of the mean (default 0.1)",
    )
    sw.add_argument("--jitter", type=number, help="the same as --jitters with one value")
    sw.add_argument(
        "--bursts",
        type=number_list,
        metavar="B,B,...",
        help="mean loss burst lengths, samples: 0 independent losses (default), "
        ">= 1 Gilbert-Elliott bursts",
    )
    sw.add_argument(
        "--duplicates",
        type=number_list,
        metavar="P,P,...",
        help="duplicate probabilities, in [0, 1] (default 0)",
    )
    sw.add_argument(
        "--profiles",
        metavar="LIST",
        help="packaged profiles or .toml files, run as they are, instead of the "
        "parametric axes above, e.g. paper-35ms,paper-500ms,bursty-35ms",
    )
    sw.add_argument(
        "--vehicles",
        metavar="N,N,...",
        help="group sizes: the scenario's first N vehicles (default: all of them)",
    )
    for option, field, key in GROUP_OPTIONS:
        sw.add_argument(
            option,
            type=number_list,
            dest=field,
            metavar="LIST",
            help=f"a group's [group] {key} values (default: the scenario's own)",
        )
    sw.add_argument("--seeds", type=int, default=1, help="seeds per grid point")
    sw.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    sw.add_argument("--jobs", type=int, default=0, help="worker processes (default 0: all cores)")
    add_method(sw)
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
    add_force(sw, "--out's sweep.csv, sweep.png and summary.md")
    sw.add_argument("--json", action="store_true", help="print the rows as JSON")
    sw.set_defaults(handler=run)
