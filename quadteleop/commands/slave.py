"""`quadteleop slave`: the 1 kHz slave process (virtual point, tracker, vehicle) with a
scenario's world (slave/node.py)."""

from __future__ import annotations

import argparse

from quadteleop.commands.common import P, add_scenario_arg, load_scenario


def run(args: argparse.Namespace) -> int:
    from channel.security import Role
    from channel.transport import transport_config_from_args
    from quadteleop.compose import build_slave, fleet_start
    from slave.node import STATE_HZ, main_entry, node_config_from_args

    # (the slave never opens its channel); a group's vehicles all fly in this one process
    scn = load_scenario(args.scenario, anywhere=True)
    starts, masses = fleet_start(scn)
    cfg = node_config_from_args(
        args,
        build_slave(scn, state_hz=STATE_HZ),
        start=starts[0] if len(starts) == 1 else starts,
        mass_init_kg=masses[0] if len(masses) == 1 else masses,
        q_send_hz=scn.rates.q_send_hz,
    )
    return main_entry(cfg, transport_config_from_args(args, Role.SLAVE))


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`slave`."""
    from slave.node import add_node_args

    s = sub.add_parser(
        "slave",
        help="the 1 kHz slave process (VP, tracker, vehicle)",
        description="The real-time slave process with a scenario's world.",
    )
    add_scenario_arg(s)
    add_node_args(s)
    s.set_defaults(handler=run)
