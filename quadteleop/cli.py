"""The `quadteleop` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: reported as one line, never a traceback."""


def _positive(kind: type = float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
        return value

    return parse


def _add_flight_parser(sub: argparse._SubParsersAction, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--no-adapt", action="store_true", help="freeze the mass estimate (no (11))")
    p.add_argument("--mass", type=_positive(), default=0.8, metavar="KG", help="true mass")
    p.add_argument(
        "--mass-init", type=_positive(), default=0.55, metavar="KG", help="initial mass estimate"
    )
    p.add_argument("--duration", type=_positive(), default=30.0, metavar="S", help="simulated time")
    p.add_argument(
        "--settle", type=float, default=10.0, metavar="S", help="metrics are taken after this time"
    )
    p.add_argument(
        "--plant",
        choices=("mixed", "dynamic"),
        default="mixed",
        help="mixed: ideal thrust and rates (eqs. 1-2); dynamic: rate loop, motor lag",
    )
    p.add_argument(
        "--drag",
        type=float,
        default=0.0,
        metavar="NS_PER_M",
        help="linear drag of the dynamic plant",
    )
    p.add_argument("--rate", type=_positive(), default=1000.0, metavar="HZ", help="controller rate")
    p.add_argument("--no-push", action="store_true", help="no hand pushes near 5 s and 11 s")
    p.add_argument("--seed", type=int, default=0, help="draws the pushes' directions and onsets")
    p.add_argument("--out", type=Path, metavar="DIR", help="write the figures (PNG) here")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(handler=_cmd_flight, experiment=name)


def _cmd_flight(args: argparse.Namespace) -> int:
    from quadteleop.flight import FlightConfig, run_flight

    if args.drag < 0:
        raise UsageError(f"--drag must be >= 0, got {args.drag}")
    if args.drag and args.plant != "dynamic":
        raise UsageError("--drag applies to --plant dynamic only")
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


def _report(metrics: dict, written: Sequence[Path], as_json: bool) -> None:
    if as_json:
        print(json.dumps(metrics))
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
        return
    width = max(len(k) for k in metrics)
    for key, value in metrics.items():
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")
    for path in written:
        print(f"wrote {path}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except UsageError as exc:
        print(f"quadteleop: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"quadteleop: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
