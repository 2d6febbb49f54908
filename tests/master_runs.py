"""The master tick flown by a simulated hand behind an impaired link, for the passivity tests
(tests/test_ticks.py, tests/test_methods.py)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from channel.messages import LatestReceiver, Sample
from core.vec import Vec3
from link.impairment import ImpairedLink
from link.profiles import load_profile
from master.devices import VirtualStylusDevice
from master.tick import MasterParams, hand_due, master_tick, master_tick_init, master_tick_params

ZERO: Vec3 = (0.0, 0.0, 0.0)


class Flight(NamedTuple):
    e_min: float  # min of PSPM's E over the ticks (E(0) for the other methods), J
    work_min: float  # min of the hand's work, summed here on the device's moves, J
    bound: float  # -E(0), J
    state: Any  # the final MasterTickState (its monitors, the method's state)


def fly_master(
    y_values: list[Vec3],
    hand_amp: float,
    hand_hz: float,
    profile: str,
    seed: int,
    method: str = "pspm",
    seconds: float = 2.0,
) -> Flight:
    """The master tick on the virtual stylus, y(k) (cycling through `y_values`) through an
    impaired link at 500 Hz, the hand target a sine of `hand_amp` at `hand_hz`. With PSPM it
    also checks 0 <= E <= Ebar on every tick."""
    laws = MasterParams(method=method)
    p = master_tick_params(laws, rate_hz=2000.0, q_send_hz=500.0, hand_hz=250.0)
    dev = VirtualStylusDevice(laws.stylus)
    dev.open()
    dev.arm()
    s = master_tick_init(p)
    link: ImpairedLink[Sample] = ImpairedLink(load_profile(profile).build(seed, "slave_to_master"))
    rx = LatestReceiver()
    y_in, work, work_min = ZERO, 0.0, 0.0
    e_min = laws.E0_J
    for k in range(int(seconds / p.dt_s)):
        t = k * p.dt_s
        if k % 4 == 0:  # the slave's y(k) at 500 Hz, whatever its values
            link.send(t, Sample(k // 4, t, y_values[(k // 4) % len(y_values)]))
        y_fresh = False
        for t_del, smp in link.pop_due_timed(t):
            if rx.accept(smp, t_del):
                y_fresh, y_in = True, smp.values  # type: ignore[assignment]
        q, qd = dev.read()
        target = (hand_amp * math.sin(2 * math.pi * hand_hz * t), 0.3 * hand_amp, 0.0)
        s, out = master_tick(p, s, k, q, qd, hand_due(p, k), target, y_fresh, y_in)
        dev.apply_force(out.tau_N)
        dev.advance(p.dt_s, out.hand_N)
        work += sum(f * (b - a) for f, a, b in zip(out.hand_N, q, dev.state.q, strict=True))
        work_min = min(work_min, work)
        if method == "pspm":
            e_min = min(e_min, s.passivity.energy)
            assert 0.0 <= s.passivity.energy <= laws.Ebar_J + 1e-12
    return Flight(e_min, work_min, -laws.E0_J, s)
