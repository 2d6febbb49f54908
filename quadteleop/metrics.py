"""The figures of merit of a teleoperation run, defined once for virtual and real time.

The co-simulation and the launcher's headless run both call `teleop_metrics` on the ticks'
monitors (real time carries them in the statuses). Definitions: docs/equations.md, sections 12
and 13.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from channel.control import optional
from core.vec import Vec3
from master.methods import REGISTRY
from master.operator import LANDED_ALTITUDE_M
from master.tick import MasterMonitors
from slave.tick import SlaveMonitors, rms_tracking_error_m
from world.scenario import Scenario

# A run's figures by name: numbers, counts, names and flags (None: not measured).
Metrics = dict[str, str | float | int | bool | None]


class LinkCounts(NamedTuple):
    """Samples sent and distinct samples taken up, per stream."""

    q_sent: int  # q(k) the master sent
    q_unique: int  # distinct q(k) the slave's receiver classified (taken or stale)
    y_sent: int  # y(k) the slave sent
    y_unique: int  # distinct y(k) the master's receiver classified


def loss_rate(links: LinkCounts) -> float:
    """1 - distinct samples received / samples sent, over both streams (nan if none sent)."""
    sent = links.q_sent + links.y_sent
    if sent <= 0:
        return math.nan
    return max(0.0, 1.0 - (links.q_unique + links.y_unique) / sent)


def teleop_metrics(
    master: MasterMonitors,
    slave: SlaveMonitors,
    links: LinkCounts,
    *,
    reservoir_final_J: float,
    receptions: int,
    modulated: int,
    mass_estimate_kg: float,
    method: str = "pspm",
) -> Metrics:
    """The shared figures (see the module's docstring). `modulated` counts what the method
    did: receptions modulated (pspm) or ticks damped (tdpa), as its registry entry says."""
    per = receptions if REGISTRY[method].per_reception else master.ticks
    return {
        "method": method,
        "min_clearance_m": slave.clearance_min_m,
        "reservoir_min_J": master.reservoir_min_J,
        "reservoir_final_J": reservoir_final_J,
        "ledger_min_J": master.reservoir_min_J,
        "passivity_activity": modulated / max(per, 1) if method != "none" else 0.0,
        "force_jump_max_N": master.force_jump_max_N,
        "operator_energy_min_J": master.hand_work_min_J,
        "operator_energy_final_J": master.hand_work_J,
        "max_force_N": master.max_force_N,
        "rms_tracking_error_m": rms_tracking_error_m(slave),
        "loss_rate": loss_rate(links),
        "pspm_receptions": receptions,
        "pspm_modulated_fraction": modulated / max(receptions, 1) if method == "pspm" else 0.0,
        "final_mass_estimate_kg": mass_estimate_kg,
        "hand_clamped": master.hand_clamped,
        "force_limited_ticks": master.limited_ticks,
        "force_shortfall_J": master.shortfall_J,
        "q_clamped": slave.q_clamped,
        "failsafe_hover_s": optional(slave.hover_at_s),
        "failsafe_land_s": optional(slave.land_at_s),
        "failsafe_resume_s": optional(slave.resume_at_s),
        "feedback_stale_s": optional(master.stale_at_s),
        "feedback_resume_s": optional(master.fresh_at_s),
    }


def vehicles_on_their_pads(scn: Scenario, positions: Sequence[Vec3 | None]) -> int:
    """How many of a group's vehicles (at `positions`, vehicles[0] first; None: not known)
    rest on their own pads: on the ground, the centre within the pad's radius."""
    pads = {p.name: p for p in scn.pads}
    on = 0
    for spec, x in zip(scn.vehicles, positions, strict=True):
        pad = pads.get(spec.pad)
        if pad is not None and x is not None and x[2] > -LANDED_ALTITUDE_M:
            on += math.hypot(x[0] - pad.centre[0], x[1] - pad.centre[1]) < pad.radius_m
    return on
