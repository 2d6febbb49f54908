"""`quadteleop master`: the 2 kHz master process (device, coupling, passivity) with a scenario's
gains (master/node.py)."""

from __future__ import annotations

import argparse

from quadteleop.commands.common import P, add_method, add_scenario_arg, load_scenario, with_method


def run(args: argparse.Namespace) -> int:
    from channel.security import Role
    from channel.transport import transport_config_from_args
    from link.profiles import load_profile
    from master.node import main_entry, node_config_from_args
    from quadteleop.compose import build_master
    from world.scenario import scenario_to_dict

    # given --channel, the master never opens the scenario's channel file: its folder rule is
    # for the processes that do
    scn = with_method(load_scenario(args.scenario, args.channel is not None), args)
    meta = {
        "seed": args.seed,
        "scenario": scenario_to_dict(scn),
        "channel": load_profile(args.channel or scn.channel).to_dict(),
    }
    cfg = node_config_from_args(
        args, build_master(scn), y_send_hz=scn.rates.y_send_hz, record_meta=meta
    )
    return main_entry(cfg, transport_config_from_args(args, Role.MASTER))


def add_parser(sub: argparse._SubParsersAction[P]) -> None:
    """`master`."""
    from master.node import add_node_args

    m = sub.add_parser(
        "master",
        help="the 2 kHz master process (device, coupling, PSPM)",
        description="The real-time master process with a scenario's gains.",
    )
    add_scenario_arg(m)
    m.add_argument("--channel", help="channel profile named in recordings' meta line")
    m.add_argument("--seed", type=int, default=0, help="seed named in recordings' meta line")
    add_method(m)
    m.add_argument("--no-pspm", action="store_true", help="the same as --method none (unsafe)")
    add_node_args(m)
    m.set_defaults(handler=run)
