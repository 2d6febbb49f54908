"""The one place where a scenario becomes a master, a slave and a channel.

Every caller builds its parts here: the virtual-time co-simulation (`quadteleop/cosim.py`), the
real-time processes (`quadteleop/processes.py`, `python -m master|slave`), the launcher and the
web UI. A scenario (`quadteleop/scenario.py`) holds the numbers; this module turns them into
the laws' own parameter records, the ticks' parameters (`master.tick.master_tick_params`,
`slave.tick.slave_tick_params`, which check them: Proposition 1's condition (25) for the stylus
workspace, the tracker's eps condition, the rates), the task and its operator.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from master.coupling import CouplingParams
from master.hand import HandParams
from master.operator import (
    Goal,
    Goto,
    IdleOperator,
    Land,
    Operator,
    TaskOperator,
    TaskParams,
    Touch,
    WiggleOperator,
)
from master.stylus import StylusParams
from master.tick import MasterParams, MasterTickParams, master_tick_params
from quadteleop.scenario import Scenario
from slave.plant import make_plant
from slave.potential import ColumnObstacle, Obstacle, PotentialSum, SphereObstacle
from slave.smoothing_filter import FilterParams
from slave.tick import SlaveParams, SlaveTickParams, slave_tick_params
from slave.tracker import TrackerGains
from slave.virtual_point import VirtualPointParams

# The slave's q_max, in workspace radii: the wall lets the hand press the handle slightly
# past the workspace radius (about 1.02 R at the default gains; the master's hand reach is
# the same 1.25 R).
Q_MAX_RADII = 1.25
HAND_REACH_RADII = Q_MAX_RADII
HAND_TIMEOUT_S = 1.0  # a browser's hand target older than this is released, s


def build_potential(scn: Scenario) -> PotentialSum:
    """The scenario's obstacles as one summed potential."""
    obstacles: list[Obstacle] = []
    for ob in scn.obstacles:
        if ob.kind == "column":
            obstacles.append(
                ColumnObstacle(
                    (ob.centre[0], ob.centre[1]), ob.radius_m, ob.influence_m, ob.strength
                )
            )
        else:
            obstacles.append(SphereObstacle(ob.centre, ob.radius_m, ob.influence_m, ob.strength))
    return PotentialSum(tuple(obstacles))


def master_laws(scn: Scenario) -> MasterParams:
    m = scn.master
    return MasterParams(
        coupling=CouplingParams(B=(m.B,) * 3, K1=(m.K1,) * 3, K=(m.K,) * 3),
        stylus=StylusParams(
            mass_kg=m.mass_kg, radius_m=m.workspace_radius_m, force_limit_N=m.force_limit_N
        ),
        hand=HandParams(K_h=m.hand_stiffness, B_h=m.hand_damping),
        E0_J=m.E0_J,
        Ebar_J=m.Ebar_J,
        use_pspm=m.pspm,
    )


def slave_laws(scn: Scenario) -> SlaveParams:
    return SlaveParams(
        potential=build_potential(scn),
        vp=VirtualPointParams(eta_per_s=scn.slave.eta),
        filt=FilterParams(b_prime_per_s=scn.slave.filter_b),
        tracker=TrackerGains(adapt=scn.slave.adapt),
        plant=make_plant(scn.slave.plant, scn.slave.mass_kg),
        q_max_m=Q_MAX_RADII * scn.master.workspace_radius_m,
    )


def build_master(
    scn: Scenario,
    *,
    laws: MasterParams | None = None,
    simulated_hand: bool = True,
    hand_timeout_s: float = math.inf,
    feedback_stale_after_s: float = 1.5,
) -> MasterTickParams:
    """The master tick's parameters for this scenario (ValueError naming the scenario)."""
    r = scn.rates
    try:
        return master_tick_params(
            master_laws(scn) if laws is None else laws,
            rate_hz=r.master_hz,
            q_send_hz=r.q_send_hz,
            hand_hz=r.operator_hz,
            hand_reach=HAND_REACH_RADII,
            hand_timeout_s=hand_timeout_s,
            feedback_stale_after_s=feedback_stale_after_s,
            simulated_hand=simulated_hand,
        )
    except ValueError as exc:
        raise ValueError(f"scenario {scn.name}: {exc}") from None


def build_slave(
    scn: Scenario,
    *,
    laws: SlaveParams | None = None,
    state_hz: float = 0.0,
    hover_after_s: float = 1.5,
    land_after_s: float = 6.0,
    land_speed_mps: float = 0.3,
) -> SlaveTickParams:
    """The slave tick's parameters; checks Proposition 1 for the stylus workspace."""
    r = scn.rates
    try:
        return slave_tick_params(
            slave_laws(scn) if laws is None else laws,
            rate_hz=r.slave_hz,
            y_send_hz=r.y_send_hz,
            state_hz=state_hz,
            hover_after_s=hover_after_s,
            land_after_s=land_after_s,
            land_speed_mps=land_speed_mps,
        )
    except ValueError as exc:
        raise ValueError(f"scenario {scn.name}: {exc}") from None


class Composition(NamedTuple):
    """Master and slave of one scenario, as every caller runs them."""

    master: MasterTickParams
    slave: SlaveTickParams
    slave_every: int  # master ticks per slave tick


def compose(scn: Scenario) -> Composition:
    """Master and slave tick parameters for a co-simulation of the scenario."""
    r = scn.rates
    return Composition(build_master(scn), build_slave(scn), round(r.master_hz / r.slave_hz))


def task_goals(scn: Scenario) -> tuple[Goal, ...]:
    """The paper's task: touch the obstacle, land on pad 1, touch again, land on pad 2, return."""
    goals: list[Goal] = []
    touch = None
    if scn.obstacles:
        ob = scn.obstacles[0]
        touch = Touch(ob.centre, ob.kind == "column", ob.influence_m, f"touch {ob.kind}")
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
    return TaskParams(
        eta=scn.slave.eta,
        compliance=1.0 + scn.master.K1 / max(scn.master.hand_stiffness, 1e-9),
        speed_mps=op.speed_mps,
        gain=op.gain,
        cruise_altitude_m=op.cruise_altitude_m,
        push_deflection_m=min(op.push_deflection_m, 0.95 * scn.master.workspace_radius_m),
    )


def build_task_monitor(scn: Scenario) -> TaskOperator:
    """Scores the paper's task from the vehicle's motion (its hand output is not used)."""
    return TaskOperator(_task_params(scn), task_goals(scn))


def build_operator(scn: Scenario) -> Operator:
    op = scn.operator
    if op.kind == "task":
        return TaskOperator(_task_params(scn), task_goals(scn))
    if op.kind == "wiggle":
        return WiggleOperator(op.wiggle_amplitude_m, op.wiggle_frequency_hz)
    return IdleOperator()
