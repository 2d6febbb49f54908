"""`python -m slave`: the 1 kHz slave process (the paper's column at the origin, default gains).

`quadteleop slave --scenario FILE` runs the same process with a scenario's world and gains.
"""

from __future__ import annotations

import argparse
import sys

from channel.security import Role
from channel.transport import transport_config_from_args
from quadteleop.compose import build_slave
from slave.node import STATE_HZ, add_node_args, main_entry, node_config_from_args
from slave.plant import make_plant
from slave.potential import ColumnObstacle, PotentialSum
from slave.virtual_point import VirtualPointParams
from world.scenario import Scenario

_DEFAULT = Scenario()  # the slave's laws with their defaults (slave/tick.py)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m slave", description=__doc__.splitlines()[0])
    laws = _DEFAULT.slave
    p.add_argument("--eta", type=float, default=laws.vp.eta_per_s, help="VP velocity scale, 1/s")
    p.add_argument("--mass", type=float, default=laws.plant.mass_kg, help="true vehicle mass, kg")
    p.add_argument("--plant", choices=("mixed", "dynamic"), default="mixed")
    p.add_argument("--no-obstacle", action="store_true", help="free space, no column")
    add_node_args(p)
    args = p.parse_args(argv)
    try:
        obstacles = () if args.no_obstacle else (ColumnObstacle((0.0, 0.0)),)
        slave = laws._replace(
            potential=PotentialSum(obstacles),
            vp=VirtualPointParams(eta_per_s=args.eta),
            plant=make_plant(args.plant, args.mass),
        )
        scn = Scenario(name="python -m slave", slave=slave, mass_init_kg=args.mass)
        cfg = node_config_from_args(
            args,
            build_slave(scn, state_hz=STATE_HZ),
            start=scn.start,
            mass_init_kg=scn.mass_init_kg,
        )
        transport = transport_config_from_args(args, Role.SLAVE)
    except ValueError as exc:
        print(f"slave: error: {exc}", file=sys.stderr)
        return 2
    return main_entry(cfg, transport)


if __name__ == "__main__":
    sys.exit(main())
