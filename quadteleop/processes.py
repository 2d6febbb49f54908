"""`quadteleop master | slave | channel`: the real-time processes with a scenario's settings.

They take the world, gains and rates from a scenario file (the packaged `paper-task` by
default), so that `quadteleop run` and a deployment across machines use one description of the
setup (`python -m channel` runs the relay alone with the defaults).
"""

from __future__ import annotations

import argparse
from typing import TypeVar

from channel.security import Role
from master.methods import method_names
from world.scenario import Scenario, scenario_to_dict

P = TypeVar("P", bound=argparse.ArgumentParser)  # the CLI's parser class


def add_scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        default="paper-task",
        help="a packaged scenario name or a TOML file (default: paper-task)",
    )


def cmd_master(args: argparse.Namespace, scn: Scenario) -> int:
    from channel.transport import transport_config_from_args
    from link.profiles import load_profile
    from master.node import main_entry, node_config_from_args
    from quadteleop.compose import build_master

    laws = scn.master
    if args.no_pspm:
        laws = laws._replace(method="none")
    elif args.method is not None:
        laws = laws._replace(method=args.method)
    params = build_master(scn, laws=laws)
    meta = {
        "seed": args.seed,
        "scenario": scenario_to_dict(scn),
        "channel": load_profile(args.channel or scn.channel).to_dict(),
    }
    cfg = node_config_from_args(
        args,
        params,
        y_send_hz=scn.rates.y_send_hz,
        record_meta=meta,
    )
    return main_entry(cfg, transport_config_from_args(args, Role.MASTER))


def cmd_slave(args: argparse.Namespace, scn: Scenario) -> int:
    from channel.transport import transport_config_from_args
    from quadteleop.compose import build_slave
    from slave.node import STATE_HZ, main_entry, node_config_from_args

    cfg = node_config_from_args(
        args,
        build_slave(scn, state_hz=STATE_HZ),
        start=scn.start,
        mass_init_kg=scn.mass_init_kg,
        q_send_hz=scn.rates.q_send_hz,
    )
    return main_entry(cfg, transport_config_from_args(args, Role.SLAVE))


def cmd_channel(args: argparse.Namespace, scn: Scenario) -> int:
    from channel.__main__ import main as channel_main

    argv = ["--profile", args.channel or scn.channel, "--seed", str(args.seed)]
    for e in args.listen:
        argv += ["--listen", e]
    for e in args.connect:
        argv += ["--connect", e]
    argv += ["--prefix", args.prefix]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    for flag, value in (
        ("--auth", args.auth),
        ("--tls-root-ca", args.tls_root_ca),
        ("--tls-cert", args.tls_cert),
        ("--tls-key", args.tls_key),
    ):
        if value:
            argv += [flag, str(value)]
    return channel_main(argv)


def add_process_parsers(sub: argparse._SubParsersAction[P]) -> None:
    """The master, slave and channel subcommands of `quadteleop`."""
    from channel.transport import add_transport_args
    from master.node import add_node_args as add_master_args
    from slave.node import add_node_args as add_slave_args

    m = sub.add_parser(
        "master",
        help="the 2 kHz master process (device, coupling, PSPM)",
        description="The real-time master process with a scenario's gains.",
    )
    add_scenario_arg(m)
    m.add_argument("--channel", help="channel profile named in recordings' meta line")
    m.add_argument("--seed", type=int, default=0, help="seed named in recordings' meta line")
    m.add_argument(
        "--method", choices=method_names(), help="the passivity method (default: the scenario's)"
    )
    m.add_argument("--no-pspm", action="store_true", help="the same as --method none (unsafe)")
    add_master_args(m)
    m.set_defaults(process=cmd_master)

    s = sub.add_parser(
        "slave",
        help="the 1 kHz slave process (VP, tracker, vehicle)",
        description="The real-time slave process with a scenario's world.",
    )
    add_scenario_arg(s)
    add_slave_args(s)
    s.set_defaults(process=cmd_slave)

    c = sub.add_parser(
        "channel",
        help="the impairing relay between master and slave",
        description="The channel relay with a scenario's (or a given) profile.",
    )
    add_scenario_arg(c)
    c.add_argument(
        "--channel",
        "--profile",
        dest="channel",
        metavar="PROFILE",
        help="none, paper-35ms, paper-500ms or a TOML file (default: the scenario's)",
    )
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--duration", type=float, metavar="S")
    add_transport_args(c)
    c.set_defaults(process=cmd_channel)
