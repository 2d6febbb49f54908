"""`python -m slave`: the 1 kHz slave process (the paper's column at the origin, default gains).

`quadteleop slave --scenario FILE` runs the same process with a scenario's world and gains.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from channel.security import Role
from channel.transport import transport_config_from_args
from quadteleop.compose import build_slave
from quadteleop.scenario import ObstacleSpec, Scenario, SlaveSpec
from slave.node import STATE_HZ, add_node_args, main_entry, node_config_from_args

_DEFAULT = SlaveSpec()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m slave", description=__doc__.splitlines()[0])
    p.add_argument("--eta", type=float, default=_DEFAULT.eta, help="VP velocity scale, 1/s")
    p.add_argument("--mass", type=float, default=_DEFAULT.mass_kg, help="true vehicle mass, kg")
    p.add_argument("--plant", choices=("mixed", "dynamic"), default=_DEFAULT.plant)
    p.add_argument("--no-obstacle", action="store_true", help="free space, no column")
    add_node_args(p)
    args = p.parse_args(argv)
    try:
        spec = dataclasses.replace(
            _DEFAULT, eta=args.eta, mass_kg=args.mass, mass_init_kg=args.mass, plant=args.plant
        )
        obstacles = () if args.no_obstacle else (ObstacleSpec(),)
        scn = Scenario(name="python -m slave", obstacles=obstacles, slave=spec)
        cfg = node_config_from_args(
            args,
            build_slave(scn, state_hz=STATE_HZ),
            start=scn.start,
            mass_init_kg=spec.mass_init_kg,
        )
        transport = transport_config_from_args(args, Role.SLAVE)
    except ValueError as exc:
        print(f"slave: error: {exc}", file=sys.stderr)
        return 2
    return main_entry(cfg, transport)


if __name__ == "__main__":
    sys.exit(main())
