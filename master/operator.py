"""Operator models: what a human does with the stylus, as scripts that react to what they see.

`TaskOperator` flies the paper's task (Sec. 5.3) as a feedback script, not a path; an operator
holds its hand target between updates at `operator_hz`, so a recording replays exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from core.vec import Vec3

ZERO: Vec3 = (0.0, 0.0, 0.0)


class OperatorView(NamedTuple):
    """What the operator perceives at one instant."""

    t_s: float  # time, s
    vehicle_x: Vec3  # vehicle position, NED m
    vehicle_v: Vec3  # vehicle velocity, NED m/s
    q: Vec3  # stylus position, m
    force_N: Vec3  # force the hand exerts on the stylus (minus what it feels), N


class Operator(Protocol):
    """Produces the hand target from what the operator sees, at the operator rate."""

    def hand_target(self, view: OperatorView) -> Vec3: ...

    @property
    def done(self) -> bool: ...


@dataclass(frozen=True, slots=True)
class Touch:
    """Fly to an obstacle and push into it until it stops the vehicle."""

    centre: Vec3  # column axis (x, y) or sphere centre, NED m
    vertical_axis: bool  # True for a column: only the horizontal direction counts
    influence_m: float  # the potential's reach from the centre/axis, m
    label: str = "touch obstacle"


@dataclass(frozen=True, slots=True)
class Land:
    """Fly above a pad, descend and land on it."""

    centre: tuple[float, float]  # (north, east), m
    radius_m: float  # pad radius, m
    label: str = "land"


@dataclass(frozen=True, slots=True)
class Goto:
    """Fly to a point and hold there."""

    point: Vec3  # NED m
    tolerance_m: float = 0.1  # how close counts as there, m
    label: str = "go to"


Goal = Touch | Land | Goto

TOUCH, LAND, GOTO = 0, 1, 2  # GoalSpec.kind
# What counts as there (the web UI's readout says why a landing or a return did not count):
LANDED_ALTITUDE_M = 0.03  # Land: on the ground, lower than this, m
LANDED_SPEED_MPS = 0.05  # Land: at rest, slower than this, m/s
GOTO_SPEED_MPS = 0.1  # Goto: held, slower than this, m/s


class GoalSpec(NamedTuple):
    """A goal as the script reads it: one record type for every kind (so that a tuple of
    them is uniform and the script compiles, core/jit.py); the label stays with the Goal."""

    kind: int  # TOUCH, LAND or GOTO
    point: Vec3  # Touch: centre (axis); Land: (north, east, 0); Goto: the point, NED m
    vertical_axis: bool  # Touch: a column (only the horizontal direction counts)
    influence_m: float  # Touch: the potential's reach, m
    radius_m: float  # Land: pad radius, m
    tolerance_m: float  # Goto: how close counts as there, m


def goal_spec(goal: Goal) -> GoalSpec:
    if isinstance(goal, Touch):
        c = goal.centre
        return GoalSpec(TOUCH, (float(c[0]), float(c[1]), float(c[2])), bool(goal.vertical_axis),
                        float(goal.influence_m), 0.0, 0.0)  # fmt: skip
    if isinstance(goal, Land):
        cx, cy = goal.centre
        return GoalSpec(LAND, (float(cx), float(cy), 0.0), False, 0.0, float(goal.radius_m), 0.0)
    pt = goal.point
    return GoalSpec(GOTO, (float(pt[0]), float(pt[1]), float(pt[2])), False, 0.0, 0.0,
                    float(goal.tolerance_m))  # fmt: skip


class TaskParams(NamedTuple):
    """How the scripted operator flies."""

    eta: float = 10.0  # VP velocity per stylus deflection, 1/s (the slave's eta)
    compliance: float = 1.2  # hand-target / stylus deflection in cruise: 1 + K1 / K_hand
    speed_mps: float = 0.5  # cruise speed aimed for, m/s
    gain: float = 1.0  # position error to commanded velocity, 1/s
    cruise_altitude_m: float = 1.0  # altitude between goals, m
    push_deflection_m: float = 0.07  # stylus deflection pushed into an obstacle, m
    descent_mps: float = 0.3  # landing descent speed, m/s
    hold_s: float = 0.5  # how long a condition must hold to count, s
    touch_hold_s: float = 1.0  # how long the operator keeps pushing into an obstacle, s
    slide_damping: float = 0.5  # sideways velocity the operator cancels while pushing, 1
    smoothing_s: float = 0.25  # hand motion time constant (a hand is not a step), s
    max_deflection_m: float = 0.075  # the operator stays inside the workspace, m


@dataclass(frozen=True, slots=True)
class TaskEvent:
    """A goal reached."""

    t_s: float  # time it was reached, s
    label: str  # the goal's label


class TaskState(NamedTuple):
    """The script's state (NaN: not yet)."""

    goal: int = 0  # index of the current goal
    since_s: float = math.nan  # when the goal's completion condition began to hold, s
    hand: Vec3 = ZERO  # current (smoothed) hand target, m
    last_t_s: float = math.nan  # time of the previous update, s


def _sat(v: Vec3, limit: float) -> Vec3:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n <= limit or n == 0.0:
        return v
    s = limit / n
    return (v[0] * s, v[1] * s, v[2] * s)


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _cruise_velocity(p: TaskParams, x: Vec3, target: Vec3) -> Vec3:
    """Velocity toward target: climb to altitude first, then move horizontally."""
    ez = target[2] - x[2]
    vz = max(-p.speed_mps, min(p.speed_mps, p.gain * ez))
    if abs(ez) > 0.3 and x[2] > -0.5:
        return (0.0, 0.0, vz)
    vxy = _sat((p.gain * (target[0] - x[0]), p.gain * (target[1] - x[1]), 0.0), p.speed_mps)
    return (vxy[0], vxy[1], vz)


def task_step(
    p: TaskParams, goals: tuple[GoalSpec, ...], s: TaskState, view: OperatorView
) -> tuple[TaskState, bool]:
    """One operator update: decide the desired deflection, move the hand toward it. Returns
    the new state and whether the goal s.goal was reached now."""
    reached = False
    if s.goal >= len(goals):
        q_des = ZERO
        s_next = s
    else:
        q_des, s_next = _pursue(p, goals[s.goal], s, view)
        reached = s_next.goal > s.goal
    target = (q_des[0] * p.compliance, q_des[1] * p.compliance, q_des[2] * p.compliance)
    dt = 0.0 if math.isnan(s.last_t_s) else view.t_s - s.last_t_s
    a = 1.0 - math.exp(-dt / p.smoothing_s) if dt > 0.0 else 0.0
    h = s.hand
    hand = (
        h[0] + a * (target[0] - h[0]),
        h[1] + a * (target[1] - h[1]),
        h[2] + a * (target[2] - h[2]),
    )
    return TaskState(s_next.goal, s_next.since_s, hand, view.t_s), reached


def _held(p: TaskParams, s: TaskState, t: float, condition: bool, hold_s: float) -> TaskState:
    if not condition:
        return TaskState(s.goal, math.nan, s.hand, s.last_t_s)
    if math.isnan(s.since_s):
        return TaskState(s.goal, t, s.hand, s.last_t_s)
    if t - s.since_s >= hold_s:
        return TaskState(s.goal + 1, math.nan, s.hand, s.last_t_s)
    return s


def _pursue(
    p: TaskParams, goal: GoalSpec, s: TaskState, view: OperatorView
) -> tuple[Vec3, TaskState]:
    x, v = view.vehicle_x, view.vehicle_v
    speed = _norm(v)
    alt = -p.cruise_altitude_m
    if goal.kind == GOTO:
        pt = goal.point
        # far from it, at cruise altitude at least (a point on the ground is flown to, not slid to)
        far = math.hypot(pt[0] - x[0], pt[1] - x[1]) > 0.3
        vel = _cruise_velocity(p, x, (pt[0], pt[1], min(alt, pt[2])) if far else pt)
        there = _norm((pt[0] - x[0], pt[1] - x[1], pt[2] - x[2]))
        s = _held(p, s, view.t_s, there < goal.tolerance_m and speed < GOTO_SPEED_MPS, p.hold_s)
        return _sat((vel[0] / p.eta, vel[1] / p.eta, vel[2] / p.eta), p.max_deflection_m), s
    if goal.kind == LAND:
        cx, cy = goal.point[0], goal.point[1]
        dxy = math.hypot(cx - x[0], cy - x[1])
        if dxy > 0.5 * goal.radius_m and x[2] < -0.05:
            vel = _cruise_velocity(p, x, (cx, cy, min(alt, x[2]) if dxy > 0.3 else x[2]))
        else:
            vxy = _sat((p.gain * (cx - x[0]), p.gain * (cy - x[1]), 0.0), p.speed_mps)
            vel = (vxy[0], vxy[1], p.descent_mps)
        on_ground = x[2] > -LANDED_ALTITUDE_M and speed < LANDED_SPEED_MPS
        landed = on_ground and dxy < goal.radius_m
        s = _held(p, s, view.t_s, landed, p.hold_s)
        if landed:
            vel = (0.0, 0.0, 0.0)
        return _sat((vel[0] / p.eta, vel[1] / p.eta, vel[2] / p.eta), p.max_deflection_m), s
    # Touch: reach cruise altitude, then head for the obstacle; inside its reach, push.
    c = goal.point
    d = (c[0] - x[0], c[1] - x[1], 0.0 if goal.vertical_axis else c[2] - x[2])
    dist = _norm(d)
    if x[2] > alt + 0.3:
        vel = _cruise_velocity(p, x, (x[0], x[1], alt))
        return (vel[0] / p.eta, vel[1] / p.eta, vel[2] / p.eta), TaskState(
            s.goal, math.nan, s.hand, s.last_t_s
        )
    u = (d[0] / dist, d[1] / dist, d[2] / dist) if dist > 0.0 else (1.0, 0.0, 0.0)
    vz = max(-p.speed_mps, min(p.speed_mps, p.gain * (alt - x[2]))) if goal.vertical_axis else 0.0
    if dist < goal.influence_m + 0.1:
        # Push toward the centre and damp the sideways slide: pushing into a convex obstacle
        # is an unstable equilibrium, and with delay an undamped push sustains an orbit.
        k = p.push_deflection_m
        vr = v[0] * u[0] + v[1] * u[1] + v[2] * u[2]
        vt = (v[0] - vr * u[0], v[1] - vr * u[1], 0.0 if goal.vertical_axis else v[2] - vr * u[2])
        cd = p.slide_damping / p.eta
        q = (k * u[0] - cd * vt[0], k * u[1] - cd * vt[1], k * u[2] - cd * vt[2] + vz / p.eta)
        blocked = dist < goal.influence_m and abs(vr) < 0.05 and speed < 0.15
    else:
        q = (
            p.speed_mps * u[0] / p.eta,
            p.speed_mps * u[1] / p.eta,
            p.speed_mps * u[2] / p.eta + vz / p.eta,
        )
        blocked = False
    s = _held(p, s, view.t_s, blocked, p.touch_hold_s)
    return _sat(q, p.max_deflection_m), s


class TaskOperator:
    """The paper's task as a feedback script over `goals`."""

    open_loop = False  # its target depends on what it sees

    def __init__(self, params: TaskParams, goals: tuple[Goal, ...]) -> None:
        self.params = params
        self.goals = goals
        self.specs = tuple(goal_spec(g) for g in goals)
        self.state = TaskState()
        self._events: list[TaskEvent] = []

    def hand_target(self, view: OperatorView) -> Vec3:
        index = self.state.goal
        self.state, reached = task_step(self.params, self.specs, self.state, view)
        if reached:
            self.reached(index, view.t_s)
        return self.state.hand

    def score(self, t_s: float, p_m: Vec3, v_mps: Vec3) -> None:
        """Score the goals from the vehicle's position and velocity at t_s alone: a monitor of
        a run it does not fly (the launcher's judge, the web UI's readout, a session's
        report), whose hand target is not used."""
        self.hand_target(OperatorView(t_s, p_m, v_mps, ZERO, ZERO))

    def reached(self, index: int, t_s: float) -> None:
        """Count goal `index` as reached at t_s (the compiled loop reports its own)."""
        self._events.append(TaskEvent(t_s, self.goals[index].label))

    @property
    def done(self) -> bool:
        return self.state.goal >= len(self.goals)

    @property
    def events(self) -> tuple[TaskEvent, ...]:
        return tuple(self._events)


@dataclass
class WiggleOperator:
    """A small sinusoidal hand motion along north: a loop that generates energy shows here."""

    amplitude_m: float = 0.01  # m
    frequency_hz: float = 0.7  # Hz
    done: bool = False
    open_loop = True  # its target depends on the time only

    def hand_target(self, view: OperatorView) -> Vec3:
        return (self.amplitude_m * math.sin(2.0 * math.pi * self.frequency_hz * view.t_s), 0.0, 0.0)


@dataclass
class IdleOperator:
    """Holds the hand at the workspace centre."""

    done: bool = False
    open_loop = True  # its target depends on the time only

    def hand_target(self, view: OperatorView) -> Vec3:
        return ZERO


# -- the registry: an operator is its class and one line here ----------------------------------


class OperatorInputs(NamedTuple):
    """What a scenario gives an operator it makes (world.scenario's [operator] table and the
    task the composer derives from the world)."""

    task: TaskParams
    goals: tuple[Goal, ...]
    wiggle_amplitude_m: float
    wiggle_frequency_hz: float


class OperatorKind(NamedTuple):
    """A kind of scripted operator: [operator] kind = its name."""

    name: str
    summary: str  # one line, for the help and the README
    scored: bool  # whether the task's figures (time, goals) describe its runs
    make: Callable[[OperatorInputs], Operator]


OPERATORS: dict[str, OperatorKind] = {}


def register_operator(kind: OperatorKind) -> OperatorKind:
    """Add `kind` to OPERATORS (its name must be new)."""
    if kind.name in OPERATORS:
        raise ValueError(f"operator {kind.name!r} is registered already")
    OPERATORS[kind.name] = kind
    return kind


def operator_kinds() -> tuple[str, ...]:
    """The registered operators' names."""
    return tuple(OPERATORS)


register_operator(
    OperatorKind("task", "the paper's task: its goals in order", True,
                 lambda i: TaskOperator(i.task, i.goals))
)  # fmt: skip
register_operator(
    OperatorKind("wiggle", "a small sinusoidal hand motion along north", False,
                 lambda i: WiggleOperator(i.wiggle_amplitude_m, i.wiggle_frequency_hz))
)  # fmt: skip
register_operator(OperatorKind("idle", "the hand at the workspace centre", False,
                               lambda i: IdleOperator()))  # fmt: skip
