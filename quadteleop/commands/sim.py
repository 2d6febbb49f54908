"""`quadteleop sim`: the paper's flights (Sec. 5.1, 5.2) and the teleoperation task (Sec. 5.3) in
virtual time."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from quadteleop.commands.common import (
    MAX_SIM_DURATION_S,
    P,
    UsageError,
    add_force,
    add_method,
    add_teleop_common,
    finish_teleop,
    load_channel,
    number,
    positive,
    print_metrics,
    refuse_existing,
    seed,
    teleop_outputs,
    teleop_scenario,
    within,
)

if TYPE_CHECKING:
    pass


MIN_FLIGHT_RATE_HZ = 50.0  # slowest controller rate of the flights, Hz (= flight.py's)


MAX_FLIGHT_RATE_HZ = 20_000.0  # fastest, Hz


def flight_figure_paths(out_dir: Path, experiment: str, adapt: bool) -> list[Path]:
    """The files `figures.flight_figures` writes into `out_dir`."""
    stem = experiment.replace("-", "_") + ("" if adapt else "_no_adapt")
    return [out_dir / f"{stem}_{n}.png" for n in ("path3d", "error_mass", "acceleration")]


def _add_flight_parser(sub: argparse._SubParsersAction[P], name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--no-adapt", action="store_true", help="freeze the mass estimate (no (11))")
    p.add_argument("--mass", type=positive(), default=0.8, metavar="KG", help="true mass")
    p.add_argument(
        "--mass-init", type=positive(), default=0.55, metavar="KG", help="initial mass estimate"
    )
    p.add_argument(
        "--duration",
        type=positive(maximum=MAX_SIM_DURATION_S),
        default=30.0,
        metavar="S",
        help=f"simulated time (at most {MAX_SIM_DURATION_S:g} s)",
    )
    p.add_argument(
        "--settle",
        type=number,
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
        type=number,
        default=0.0,
        metavar="NS_PER_M",
        help="linear drag of the dynamic plant",
    )
    p.add_argument(
        "--rate",
        type=within(MIN_FLIGHT_RATE_HZ, MAX_FLIGHT_RATE_HZ),
        default=1000.0,
        metavar="HZ",
        help=f"controller rate, in [{MIN_FLIGHT_RATE_HZ:g}, {MAX_FLIGHT_RATE_HZ:g}] Hz",
    )
    p.add_argument("--no-push", action="store_true", help="no hand pushes near 5 s and 11 s")
    p.add_argument("--seed", type=seed, default=0, help="draws the pushes' directions and onsets")
    p.add_argument("--out", type=Path, metavar="DIR", help="write the figures (PNG) here")
    add_force(p, "--out's figures")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(handler=_cmd_flight, experiment=name)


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
        refuse_existing(args, [("--out", f) for f in paths])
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
    print_metrics(res.metrics, written, args.json)
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from quadteleop.cosim import run_teleop

    scn = teleop_scenario(args)
    limit = max(MAX_SIM_DURATION_S, scn.duration_max_s)
    if args.duration is not None and args.duration > limit:
        raise UsageError(f"--duration must be <= {limit:g} s, got {args.duration:g}")
    if args.channel is not None:
        profile = load_channel(args.channel, anywhere=args.allow_trace_path)
    else:
        where = f"scenario {scn.name}: channel"
        profile = load_channel(scn.channel, where, args.allow_trace_path)
    teleop_outputs(args, profile.name)
    try:
        res = run_teleop(scn, profile, seed=args.seed, duration_s=args.duration)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return finish_teleop(args, scn, profile, args.seed, res)


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`sim velocity-field | trajectory | teleop`: the paper's experiments in virtual time."""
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
        help="a packaged profile (none, paper-35ms, paper-500ms, bursty-35ms, outage-demo) or a "
        "TOML file (default: the scenario's)",
    )
    tp.add_argument("--seed", type=seed, default=0, help="channel seed")
    tp.add_argument(
        "--duration",
        type=positive(),
        metavar="S",
        help="stop after S simulated seconds (default: when the task is done; at most "
        f"{MAX_SIM_DURATION_S:g} s or the scenario's duration_max_s)",
    )
    add_method(tp)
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
    add_teleop_common(tp, "--record's file and --out's figures")
    tp.set_defaults(handler=_cmd_teleop)
