"""One tick of the master: PSPM at receptions, the coupling (28), the device.

As implemented: docs/equations.md, sections 9 and 10.

    at a reception of y(k):  ybar(k) = PSPM(q(t_k), y(k))      (or ybar = y without PSPM)
    every tick:              tau = -B q' - K1 q - K (q - ybar),  M q'' = sat(tau) + f + f_wall

`master_receive` and `master_step` are pure: the 2 kHz real-time master and the virtual-time
co-simulation run the same code; the device is the virtual stylus here and the Omega.3 (whose
own dynamics replace `stylus_step`) in the real-time process.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from master.coupling import CouplingParams, coupling_force
from master.hand import HandParams, hand_force
from master.pspm import (
    PSPMParams,
    PSPMState,
    pspm_init,
    pspm_observe,
    pspm_receive,
    sampled_harvest_damping,
)
from master.stylus import StylusParams, StylusState, saturate_force, stylus_step

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class MasterParams:
    """Device, coupling, PSPM and hand."""

    coupling: CouplingParams = field(default_factory=CouplingParams)  # B, K1, K of (28)
    stylus: StylusParams = field(default_factory=StylusParams)  # M, workspace, force limit
    hand: HandParams = field(default_factory=HandParams)  # operator grip
    E0_J: float = 0.05  # initial reservoir, J
    Ebar_J: float = 0.1  # reservoir cap, J
    use_pspm: bool = True  # False: ybar = y (to show why PSPM is needed)
    dt_s: float = 0.0005  # master tick, s (the coupling force is held over it)
    pspm: PSPMParams = field(init=False)  # derived: PSPM must modulate the coupling's own K, B

    def __post_init__(self) -> None:
        # A coupling force held over a tick dissipates slightly less than B q'^2: harvesting
        # with the derated B keeps the sampled loop exactly passive (see pspm.py).
        c = self.coupling
        B = sampled_harvest_damping(c.B, c.K1, c.K, self.stylus.mass_kg, self.dt_s)
        object.__setattr__(self, "pspm", PSPMParams(K=c.K, B=B, Ebar=self.Ebar_J))


@dataclass(frozen=True, slots=True)
class MasterState:
    device: StylusState  # handle position and velocity
    pspm: PSPMState  # reservoir, held ybar, interval range


@dataclass(frozen=True, slots=True)
class MasterOutput:
    """What one tick produced (at its start time)."""

    tau_N: Vec3  # coupling force applied to the device (after the force limit), N
    hand_N: Vec3  # force of the hand on the device, N


def master_init(params: MasterParams, t0: float = 0.0) -> MasterState:
    """Device at rest at the centre, ybar = 0, E = E0."""
    return MasterState(StylusState(ZERO, ZERO), pspm_init(params.pspm, params.E0_J, ZERO, t0))


def master_receive(params: MasterParams, state: MasterState, t: float, y: Vec3) -> MasterState:
    """A feedback sample y(k) arrived at t: modulate it (or not) into the held ybar."""
    if params.use_pspm:
        pspm_state, _ = pspm_receive(params.pspm, state.pspm, t, state.device.q, y)
    else:
        pspm_state = replace(state.pspm, ybar=y, receptions=state.pspm.receptions + 1)
    return MasterState(state.device, pspm_state)


def master_step(
    params: MasterParams, state: MasterState, t: float, hand_target: Vec3, dt: float
) -> tuple[MasterState, MasterOutput]:
    """One tick with the virtual stylus: `master_force`, the hand's force, the device by dt."""
    dev = state.device
    pspm_state, tau = master_force(params, state.pspm, t, dev.q, dev.q_dot)
    f = hand_force(params.hand, hand_target, ZERO, dev.q, dev.q_dot)
    dev_next = stylus_step(params.stylus, dev, tau, f, dt)
    return MasterState(dev_next, pspm_state), MasterOutput(tau, f)


def master_force(
    params: MasterParams, pspm_state: PSPMState, t: float, q: Vec3, q_dot: Vec3
) -> tuple[PSPMState, Vec3]:
    """Observe q for D and return the force (28) to apply, after the force limit."""
    pspm_state = pspm_observe(params.pspm, pspm_state, t, q)
    tau = saturate_force(
        coupling_force(params.coupling, q, q_dot, pspm_state.ybar), params.stylus.force_limit_N
    )
    return pspm_state, tau
