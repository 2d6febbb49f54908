"""The one place where a scenario becomes a master tick, a slave tick and the task.

Every caller builds its ticks, task and channel here, and every command composes its scenario
when it loads it: a scenario the ticks would refuse is one line naming the file, table and key.
"""

from __future__ import annotations

from typing import NamedTuple

from core.vec import Vec3
from master.operator import (
    OPERATORS,
    Goal,
    Goto,
    Land,
    Operator,
    OperatorInputs,
    TaskOperator,
    TaskParams,
    Touch,
)
from master.tick import MasterParams, MasterTickParams, master_tick_params
from slave.group import GroupError, GroupParams, centred, check_places
from slave.leash import LIFTOFF_TOLERANCE
from slave.tick import LONE, SlaveParams, SlaveTickParams, slave_tick_params
from world.scenario import Q_MAX_RADII, Scenario, obstacle_centre, obstacle_kind


def build_master(
    scn: Scenario,
    *,
    laws: MasterParams | None = None,
    simulated_hand: bool = True,
    where: str | None = None,
) -> MasterTickParams:
    """The master tick's parameters for this scenario (ValueError naming `where`, by default
    the scenario); the real-time node sets its device's force limit, its hand's timeout and its
    watchdog on them."""
    r = scn.rates
    try:
        return master_tick_params(
            scn.master if laws is None else laws,
            rate_hz=r.master_hz,
            q_send_hz=r.q_send_hz,
            hand_hz=r.operator_hz,
            hand_reach=Q_MAX_RADII,
            simulated_hand=simulated_hand,
        )
    except ValueError as exc:
        raise ValueError(f"{where or _named(scn)}: master: {exc}") from None


def build_slave(
    scn: Scenario,
    *,
    laws: SlaveParams | None = None,
    state_hz: float = 0.0,
    where: str | None = None,
) -> SlaveTickParams:
    """The slave tick's parameters (ValueError naming `where`, by default the scenario):
    Proposition 1 for the stylus workspace, the tracker's conditions, the rates, the initial
    mass estimate (`_check_mass_init`); the failsafe's defaults."""
    r = scn.rates
    laws = scn.slave if laws is None else laws
    fleet = scn.fleet
    try:
        for k, v in enumerate(fleet):
            who = f"vehicles[{k}].mass_init_kg" if scn.vehicles else "mass_init_kg"
            mass = v.mass_kg or laws.plant.mass_kg
            _check_mass_init(laws, v.start, v.mass_init_kg or scn.mass_init_kg, mass, who)
        group = group_params(scn)
        params = slave_tick_params(
            laws,
            rate_hz=r.slave_hz,
            y_send_hz=r.y_send_hz,
            state_hz=state_hz,
            group=group,
            masses_kg=tuple(v.mass_kg or laws.plant.mass_kg for v in fleet),
        )
        if group.size > 1:
            check_places(group, [v.start for v in fleet], laws.vp.eta_per_s, laws.q_max_m)
        return params
    except GroupError as exc:
        raise ValueError(f"{where or _named(scn)}: group: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"{where or _named(scn)}: slave: {exc}") from None


def _named(scn: Scenario) -> str:
    return f"scenario {scn.name}"


def group_params(scn: Scenario) -> GroupParams:
    """The group's terms of the potential (one vehicle: none), its offsets centred."""
    if not scn.vehicles:
        return LONE
    g = scn.group
    offsets = centred([v.offset for v in scn.vehicles])
    return GroupParams(g.avoid_gain, g.avoid_distance_m, g.formation_gain, offsets, g.separation_m)


def fleet_start(scn: Scenario) -> tuple[tuple[Vec3, ...], tuple[float, ...]]:
    """Each vehicle's start and initial mass estimate, for `slave_tick_init`."""
    fleet = scn.fleet
    return (
        tuple(v.start for v in fleet),
        tuple(float(v.mass_init_kg or scn.mass_init_kg) for v in fleet),
    )


def _check_mass_init(laws: SlaveParams, start: Vec3, m0: float, m: float, key: str) -> None:
    """The initial mass estimate lies within the tracker's projection bounds; a start in the
    air near obstacles needs it within LIFTOFF_TOLERANCE of the vehicle's mass, as only a
    lift-off measures the mass (`slave.leash`) and the tracker's transient from a wrong one is
    not bounded by the leash."""
    lo, hi = laws.limits.mass_bounds_kg
    if not lo <= m0 <= hi:
        raise ValueError(f"{key} = {m0:g} is outside the tracker's mass bounds [{lo:g}, {hi:g}] kg")
    if (
        laws.potential.obstacles
        and start[2] < 0.0
        and abs(m0 - m) > LIFTOFF_TOLERANCE * m * (1.0 + 1e-9)
    ):
        raise ValueError(
            f"{key} = {m0:g} kg is more than {100 * LIFTOFF_TOLERANCE:g} % off the "
            f"vehicle's {m:g} kg for a start in the air near obstacles (the tracker's transient "
            "from it is not bounded by the leash): start on the ground (start z = 0), where "
            "the lift-off measures the mass"
        )


class Composition(NamedTuple):
    """Master and slave of one scenario, as every caller runs them."""

    master: MasterTickParams
    slave: SlaveTickParams
    slave_every: int  # master ticks per slave tick


def compose(scn: Scenario, where: str | None = None) -> Composition:
    """Master and slave tick parameters for a co-simulation of the scenario; a scenario the
    ticks would refuse is a ValueError naming `where` (by default the scenario), the table and
    the key."""
    r = scn.rates
    return Composition(
        build_master(scn, where=where),
        build_slave(scn, where=where),
        round(r.master_hz / r.slave_hz),
    )


GROUP_WAYPOINT_TOLERANCE_M = 0.25  # a group's centre at a waypoint, within this, m


def task_goals(scn: Scenario) -> tuple[Goal, ...]:
    """The paper's task: touch the obstacle, land on pad 1, touch again, land on pad 2, return.
    A group's (waypoints given, or pads named by its vehicles): its centre through the
    operator's waypoints, then down onto the vehicles' pads (the formation's centre over their
    centre)."""
    if scn.operator.waypoints or any(v.pad for v in scn.vehicles):
        return _group_goals(scn)
    goals: list[Goal] = []
    touch = None
    if scn.obstacles:
        ob = scn.obstacles[0]
        kind = obstacle_kind(ob)
        touch = Touch(obstacle_centre(ob), kind == "column", ob.influence_m, f"touch {kind}")
    pads = [Land(p.centre, p.radius_m, f"land on {p.name}") for p in scn.pads[:2]]
    for pad in pads:
        if touch is not None:
            goals.append(touch)
        goals.append(pad)
    if not pads and touch is not None:
        goals.append(touch)
    goals.append(Goto(scn.start, 0.1, "return to start"))
    return tuple(goals)


def _group_goals(scn: Scenario) -> tuple[Goal, ...]:
    goals: list[Goal] = [
        Goto(w, GROUP_WAYPOINT_TOLERANCE_M, f"waypoint {k + 1}")
        for k, w in enumerate(scn.operator.waypoints)
    ]
    pads = {p.name: p for p in scn.pads}
    mine = [pads[v.pad] for v in scn.vehicles if v.pad]
    if mine:
        n = len(mine)
        centre = (sum(p.centre[0] for p in mine) / n, sum(p.centre[1] for p in mine) / n)
        radius = min(p.radius_m for p in mine)
        goals.append(Land(centre, radius, "land the group on its pads"))
    return tuple(goals)


def _task_params(scn: Scenario) -> TaskParams:
    op = scn.operator
    m = scn.master
    return TaskParams(
        eta=scn.slave.vp.eta_per_s,
        compliance=1.0 + m.coupling.K1[0] / max(m.hand.K_h, 1e-9),
        speed_mps=op.speed_mps,
        gain=op.gain,
        cruise_altitude_m=op.cruise_altitude_m,
        push_deflection_m=min(op.push_deflection_m, 0.95 * m.stylus.radius_m),
    )


def build_task_monitor(scn: Scenario) -> TaskOperator:
    """Scores the paper's task from the vehicle's motion (its hand output is not used)."""
    return TaskOperator(_task_params(scn), task_goals(scn))


def build_operator(scn: Scenario) -> Operator:
    """The scenario's scripted operator (master.operator.OPERATORS)."""
    op = scn.operator
    inputs = OperatorInputs(
        _task_params(scn), task_goals(scn), op.wiggle_amplitude_m, op.wiggle_frequency_hz
    )
    return OPERATORS[op.kind].make(inputs)
