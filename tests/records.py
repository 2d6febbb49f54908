"""Valid status records for the tests, with the fields a test cares about changed."""

from __future__ import annotations

import dataclasses
from typing import Any

from channel.control import MasterStatus, Refusal, RoundTrip, SlaveStatus, Timing
from core.modes import Failsafe, Feedback


def master_status(**fields: Any) -> MasterStatus:
    """A valid MasterStatus, as a master at rest would send it, with `fields` changed."""
    base = MasterStatus(
        t_s=1.0,
        device="stylus",
        timing=Timing(10, 1.0, 2.0, 3.0, 4.0, 0, 0),
        feedback=Feedback.FRESH,
        y_age_s=0.002,
        energy_J=0.05,
        reservoir_min_J=0.05,
        operator_energy_J=0.0,
        operator_energy_min_J=0.0,
        max_force_N=0.0,
        hand_clamped=0,
        force_limited=0,
        force_shortfall_J=0.0,
        feedback_stale_s=None,
        feedback_resume_s=None,
        receptions=1,
        modulated=0,
        q_sent=1,
        y_received=1,
        y_unique=1,
        hand_received=0,
        rejects={},
        refused=None,
        refusals=0,
        gains={"K": 150.0, "K1": 40.0, "B": 4.0},
        gain_limits={"K": (1.0, 2000.0)},
        recording=None,
        recordings=(),
        replay_done=None,
        round_trip=RoundTrip(0, None, None, None, None),
    )
    return dataclasses.replace(base, **fields)


def slave_status(**kw: Any) -> SlaveStatus:
    """A valid SlaveStatus of a hovering slave, with `kw` changed."""
    base = SlaveStatus(
        t_s=1.0,
        failsafe=Failsafe.HOVER,
        q_age_s=1.6,
        timing=Timing(5, 1.0, 2.0, None, 3.0, 0, 0),
        x_m=(1.0, 2.0, -1.0),
        v_mps=(0.0, 0.0, 0.0),
        mass_estimate_kg=0.8,
        min_clearance_m=None,
        rms_tracking_error_m=0.001,
        failsafe_hover_s=1.5,
        failsafe_land_s=None,
        failsafe_resume_s=None,
        y_sent=10,
        q_received=3,
        q_unique=3,
        q_rejected=0,
        q_clamped=0,
        q_max_m=0.1,
        rejects={"q": {"rate": 2}},
        refused=Refusal("set_eta", "gains: eta = 99 is outside [0.5, 38.6] 1/s"),
        refusals=1,
        eta_per_s=10.0,
        eta_limits=(0.5, 38.6),
    )
    return dataclasses.replace(base, **kw)
