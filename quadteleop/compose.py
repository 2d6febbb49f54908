"""The one place where a scenario becomes a master tick, a slave tick and the task.

Every caller builds its ticks, task and channel here, and every command composes its scenario
when it loads it: a scenario the ticks would refuse is one line naming the file, table and key.
"""

from __future__ import annotations

from typing import NamedTuple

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
from slave.leash import LIFTOFF_TOLERANCE
from slave.tick import SlaveParams, SlaveTickParams, slave_tick_params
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
    try:
        _check_mass_init(scn, scn.slave if laws is None else laws)
        return slave_tick_params(
            scn.slave if laws is None else laws,
            rate_hz=r.slave_hz,
            y_send_hz=r.y_send_hz,
            state_hz=state_hz,
        )
    except ValueError as exc:
        raise ValueError(f"{where or _named(scn)}: slave: {exc}") from None


def _named(scn: Scenario) -> str:
    return f"scenario {scn.name}"


def _check_mass_init(scn: Scenario, laws: SlaveParams) -> None:
    """The initial mass estimate lies within the tracker's projection bounds; a start in the
    air near obstacles needs it within LIFTOFF_TOLERANCE of the vehicle's mass, as only a
    lift-off measures the mass (`slave.leash`) and the tracker's transient from a wrong one is
    not bounded by the leash."""
    m0 = scn.mass_init_kg
    lo, hi = laws.limits.mass_bounds_kg
    if not lo <= m0 <= hi:
        raise ValueError(
            f"mass_init_kg = {m0:g} is outside the tracker's mass bounds [{lo:g}, {hi:g}] kg"
        )
    m = laws.plant.mass_kg
    if (
        laws.potential.obstacles
        and scn.start[2] < 0.0
        and abs(m0 - m) > LIFTOFF_TOLERANCE * m * (1.0 + 1e-9)
    ):
        raise ValueError(
            f"mass_init_kg = {m0:g} kg is more than {100 * LIFTOFF_TOLERANCE:g} % off the "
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


def task_goals(scn: Scenario) -> tuple[Goal, ...]:
    """The paper's task: touch the obstacle, land on pad 1, touch again, land on pad 2, return."""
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
