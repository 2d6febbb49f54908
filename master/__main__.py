"""`python -m master`: the 2 kHz master process with the default gains (or flags).

`quadteleop master --scenario FILE` runs the same process with a scenario's gains and rates.
"""

from __future__ import annotations

import argparse
import sys

from channel.security import Role
from channel.transport import transport_config_from_args
from master.coupling import CouplingParams
from master.methods import METHODS
from master.node import add_node_args, main_entry, node_config_from_args
from quadteleop.compose import build_master
from world.scenario import Scenario

_DEFAULT = Scenario().master  # the master's laws with their defaults (master/tick.py)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m master", description=__doc__.splitlines()[0])
    c = _DEFAULT.coupling
    p.add_argument("--K", type=float, default=c.K[0], help="coupling stiffness K, N/m")
    p.add_argument("--K1", type=float, default=c.K1[0], help="centring stiffness K1, N/m")
    p.add_argument("--B", type=float, default=c.B[0], help="coupling damping B, N s/m")
    p.add_argument("--E0", type=float, default=_DEFAULT.E0_J, help="initial PSPM reservoir, J")
    p.add_argument("--Ebar", type=float, default=_DEFAULT.Ebar_J, help="PSPM reservoir cap, J")
    p.add_argument("--method", choices=METHODS, default="pspm", help="the passivity method")
    p.add_argument("--no-pspm", action="store_true", help="the same as --method none (unsafe)")
    add_node_args(p)
    args = p.parse_args(argv)
    try:
        laws = _DEFAULT._replace(
            coupling=CouplingParams(B=(args.B,) * 3, K1=(args.K1,) * 3, K=(args.K,) * 3),
            E0_J=args.E0,
            Ebar_J=args.Ebar,
            method="none" if args.no_pspm else args.method,
        )
        scn = Scenario(name="python -m master", master=laws)
        cfg = node_config_from_args(args, build_master(scn))
        transport = transport_config_from_args(args, Role.MASTER)
    except ValueError as exc:
        print(f"master: error: {exc}", file=sys.stderr)
        return 2
    return main_entry(cfg, transport)


if __name__ == "__main__":
    sys.exit(main())
