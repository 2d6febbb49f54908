"""Theorem 2 in closed loop: device + hand + coupling (28) + PSPM at 2 kHz, impaired feedback.

The operator's energy W(n) = sum_m f(m).(q(m+1) - q(m)) must stay above -(E(0) + S(0)),
S = 1/2 M q'^2 + 1/2 q^T K1 q + 1/2 ||q - ybar||_K^2 + wall energy, for any delay, loss,
duplication, reordering and value of y.

In continuous time D never exceeds what B dissipated (Cauchy-Schwarz, which holds for the
samples too and is checked at every reception below). The sampled loop dissipates a little
less than h q'^T B q' per tick: tau is held (its springs leak 1/2 dq^T (K1 + K) dq) and the
damper acts with q'(n), not q'(n+1). Two statements are therefore tested:
- harvesting with B (docs/equations.md, section 10): W(n) >= -(E(0) + S(0)) - A(n), with the
  sampled-data allowance
  A(n) = sum_m 1/2 h^2 q'(m+1)^T (K1 + K + B^2 / M) q'(m+1), at most
  h/2 max((K1 + K)/B + B/M) = 1.6 % of B's dissipation at the default gains, and a persistent
  adversary does get part of it;
- harvesting with `sampled_harvest_damping` (B less that margin): W(n) >= -(E(0) + S(0))
  exactly, for ever.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.vec import Vec3
from master.coupling import CouplingParams, coupling_force, coupling_potential
from master.hand import HandParams, hand_force
from master.pspm import PSPM, sampled_harvest_damping
from master.stylus import StylusParams, StylusState, kinetic_energy, stylus_step, wall_potential
from tests.tiers import examples

DT = 0.0005  # master period, s (2 kHz)
ZERO = (0.0, 0.0, 0.0)
# Theorem 2 is about (28) itself: no actuator limit here (saturation is a caveat, see below).
UNSATURATED = StylusParams(force_limit_N=math.inf)
SPEC_COUPLING = CouplingParams()

HandTarget = Callable[[float], tuple[Vec3, Vec3]]  # t -> (h, h'), m and m/s
Feedback = Callable[[float, StylusState, random.Random], Vec3]  # y(k) made at its send time


@dataclass(frozen=True)
class Channel:
    """Feedback path slave -> master, drawn sample by sample with the run's random.Random."""

    delay_min_s: float  # shortest delay, s
    delay_max_s: float  # longest delay (uniform in between), s
    loss: float  # probability that a sample is lost
    duplicate: float  # probability that a delivered sample arrives a second time
    send_every: int  # master ticks between two feedback samples


@dataclass
class Run:
    work: np.ndarray  # (N,) operator energy W(n) after each tick, J
    allowance: np.ndarray  # (N,) sampled-data allowance A(n), J
    dissipated: np.ndarray  # (N,) energy dissipated by B, J
    stored0: float  # S(0), J
    E0: float  # initial reservoir, J
    energies: list[float]  # E(k) after each reception, J
    receptions: int
    modulated: int
    max_tau_N: float  # largest coupling force commanded, N

    @property
    def margin(self) -> np.ndarray:
        """W(n) + E(0) + S(0) + A(n): >= 0 when harvesting with the coupling's B."""
        return self.work + self.E0 + self.stored0 + self.allowance

    @property
    def exact_margin(self) -> np.ndarray:
        """W(n) + E(0) + S(0): >= 0 when harvesting with `sampled_harvest_damping`."""
        return self.work + self.E0 + self.stored0


def waves(spec: list[tuple[Vec3, float, float]], offset: Vec3 = ZERO) -> HandTarget:
    """Hand target h(t) = offset + sum_j a_j sin(2 pi f_j t + phi_j), with h'."""

    def target(t: float) -> tuple[Vec3, Vec3]:
        h = list(offset)
        hd = [0.0, 0.0, 0.0]
        for amp, freq, phase in spec:
            w = 2.0 * math.pi * freq
            s, c = math.sin(w * t + phase), math.cos(w * t + phase)
            for i in range(3):
                h[i] += amp[i] * s
                hd[i] += amp[i] * w * c
        return (h[0], h[1], h[2]), (hd[0], hd[1], hd[2])

    return target


def simulate(
    *,
    hand_target: HandTarget,
    feedback: Feedback,
    channel: Channel,
    seed: int,
    duration_s: float,
    use_pspm: bool = True,
    coupling: CouplingParams = SPEC_COUPLING,
    device: StylusParams = UNSATURATED,
    E0: float = 0.05,
    Ebar: float = 0.1,
    q0: Vec3 = ZERO,
    v0: Vec3 = ZERO,
    harvest_B: Vec3 | None = None,
) -> Run:
    """Run the master loop; with PSPM, check every reception's bookkeeping on the way.
    harvest_B: the damping PSPM reharvests (default: the coupling's B)."""
    rng = random.Random(seed)
    hand = HandParams()
    B, K1, K, M = coupling.B, coupling.K1, coupling.K, device.mass_kg
    Bh = B if harvest_B is None else harvest_B
    leak_w = [0.5 * DT * DT * (K1[i] + K[i] + B[i] * B[i] / M) for i in range(3)]
    pspm = PSPM(K=K, B=Bh, E0=E0, Ebar=Ebar)
    s = StylusState(q0, v0)
    ybar: Vec3 = ZERO
    stored0 = kinetic_energy(device, s) + coupling_potential(coupling, q0, ybar)
    stored0 += wall_potential(device, q0)
    pending: list[tuple[int, int, Vec3]] = []  # (arrival tick, send order, y)
    sent = 0
    n_steps = round(duration_s / DT)
    work = np.empty(n_steps)
    allowance = np.empty(n_steps)
    dissipated = np.empty(n_steps)
    W = A = WB = 0.0
    energies: list[float] = []
    receptions = modulated = 0
    max_tau = 0.0
    # the test's own account of the current PSPM interval
    t_last, hi, lo, wB_interval = 0.0, list(q0), list(q0), 0.0

    for n in range(n_steps):
        t = n * DT
        q, v = s.q, s.q_dot
        if use_pspm:
            pspm.observe(t, q)
        for i in range(3):
            hi[i], lo[i] = max(hi[i], q[i]), min(lo[i], q[i])
        if n % channel.send_every == 0:
            y = feedback(t, s, rng)
            copies = 0 if rng.random() < channel.loss else 1 + (rng.random() < channel.duplicate)
            for _ in range(copies):
                delay = rng.uniform(channel.delay_min_s, channel.delay_max_s)
                heapq.heappush(pending, (n + round(delay / DT), sent, y))
                sent += 1
        while pending and pending[0][0] <= n:
            y = heapq.heappop(pending)[2]
            receptions += 1
            if not use_pspm:
                ybar = y
                continue
            E_prev, ybar_prev = pspm.energy, pspm.ybar
            dt = t - t_last
            D = sum(Bh[i] * (hi[i] - lo[i]) ** 2 for i in range(3)) / dt if dt > 0.0 else 0.0
            assert D <= wB_interval * (1.0 + 1e-9) + 1e-15  # D never exceeds B's dissipation
            P_old = 0.5 * sum(K[i] * (q[i] - ybar_prev[i]) ** 2 for i in range(3))
            P_y = 0.5 * sum(K[i] * (q[i] - y[i]) ** 2 for i in range(3))
            level = P_old + E_prev + D
            ybar = pspm.receive(t, q, y)
            P_new = 0.5 * sum(K[i] * (q[i] - ybar[i]) ** 2 for i in range(3))
            E = pspm.energy
            assert 0.0 <= E <= Ebar
            assert P_new <= level * (1.0 + 1e-12)
            assert abs(E - min(level - P_new, Ebar)) <= 1e-12 * (1.0 + level)
            if P_y <= level * (1.0 - 1e-9):
                assert ybar == y
            elif P_y > level * (1.0 + 1e-9):
                assert ybar != y
            energies.append(E)
            t_last, hi, lo, wB_interval = t, list(q), list(q), 0.0
        if use_pspm:
            modulated = pspm.modulated
        h, hd = hand_target(t)
        tau = coupling_force(coupling, q, v, ybar)
        max_tau = max(max_tau, math.sqrt(tau[0] ** 2 + tau[1] ** 2 + tau[2] ** 2))
        f = hand_force(hand, h, hd, q, v)
        nxt = stylus_step(device, s, tau, f, DT)
        qn, vn = nxt.q, nxt.q_dot
        W += f[0] * (qn[0] - q[0]) + f[1] * (qn[1] - q[1]) + f[2] * (qn[2] - q[2])
        dWB = DT * (B[0] * vn[0] ** 2 + B[1] * vn[1] ** 2 + B[2] * vn[2] ** 2)
        WB += dWB
        wB_interval += dWB
        A += leak_w[0] * vn[0] ** 2 + leak_w[1] * vn[1] ** 2 + leak_w[2] * vn[2] ** 2
        work[n], allowance[n], dissipated[n] = W, A, WB
        s = nxt

    return Run(work, allowance, dissipated, stored0, E0, energies, receptions, modulated, max_tau)


def echo(gain: float, offset: Vec3 = ZERO) -> Feedback:
    """y = gain q(t_send) + offset: a (scaled) position echo, delayed by the channel."""
    return lambda t, s, rng: tuple(gain * s.q[i] + offset[i] for i in range(3))  # type: ignore[return-value]


def lead(L_s: float) -> Feedback:
    """y = q + L q': a set position running ahead of the motion, pushing the device along."""
    return lambda t, s, rng: tuple(s.q[i] + L_s * s.q_dot[i] for i in range(3))  # type: ignore[return-value]


def pump(a_m: float) -> Feedback:
    """y = q + a q'/|q'|: a set position a metres ahead, the most power for a spring of K."""

    def y(t: float, s: StylusState, rng: random.Random) -> Vec3:
        n = math.sqrt(sum(v * v for v in s.q_dot))
        if n == 0.0:
            return s.q
        return tuple(s.q[i] + a_m * s.q_dot[i] / n for i in range(3))  # type: ignore[return-value]

    return y


def noise(scale_m: float) -> Feedback:
    """y uniform in a box of half-width scale: feedback unrelated to anything."""
    return lambda t, s, rng: tuple(rng.uniform(-scale_m, scale_m) for _ in range(3))  # type: ignore[return-value]


small = st.floats(-0.03, 0.03)
feedbacks = st.one_of(
    st.builds(echo, st.floats(-3.0, 3.0), st.tuples(small, small, small)),
    st.builds(lead, st.floats(-0.3, 0.3)),
    st.builds(pump, st.floats(0.0, 0.1)),
    st.builds(noise, st.floats(1e-3, 1.0)),
)
channels = st.builds(
    lambda d0, spread, loss, dup, every: Channel(d0, d0 + spread, loss, dup, every),
    st.floats(0.0, 0.6),
    st.floats(0.0, 0.2),
    st.floats(0.0, 0.9),
    st.floats(0.0, 0.3),
    st.sampled_from([1, 4, 20, 100]),
)
hand_motions = st.builds(
    waves,
    st.lists(
        st.tuples(st.tuples(small, small, small), st.floats(0.1, 6.0), st.floats(0.0, 6.3)),
        min_size=1,
        max_size=3,
    ),
    st.tuples(small, small, small),
)
gains = st.builds(
    CouplingParams,
    B=st.tuples(*(st.floats(2.0, 8.0),) * 3),
    K1=st.tuples(*(st.floats(5.0, 60.0),) * 3),
    K=st.tuples(*(st.floats(50.0, 300.0),) * 3),
)


def derated(c: CouplingParams, device: StylusParams = UNSATURATED) -> Vec3:
    return sampled_harvest_damping(c.B, c.K1, c.K, device.mass_kg, DT)


closed_loops = dict(
    seed=st.integers(0, 2**32 - 1),
    hand_target=hand_motions,
    feedback=feedbacks,
    channel=channels,
    coupling=st.one_of(st.just(CouplingParams()), gains),
    E0=st.floats(0.0, 0.1),
    q0=st.tuples(small, small, small),
    v0=st.tuples(*(st.floats(-0.2, 0.2),) * 3),
)


@settings(max_examples=examples(40), deadline=None)
@given(**closed_loops)
def test_master_is_passive_for_any_feedback(
    seed, hand_target, feedback, channel, coupling, E0, q0, v0
) -> None:
    """Harvesting with B: Theorem 2 up to the sampled-data allowance, which is as small as
    stated."""
    run = simulate(
        hand_target=hand_target,
        feedback=feedback,
        channel=channel,
        seed=seed,
        duration_s=3.0,
        coupling=coupling,
        E0=E0,
        q0=q0,
        v0=v0,
    )
    assert run.margin.min() >= -1e-12
    eps = max(
        DT / 2 * ((coupling.K1[i] + coupling.K[i]) / coupling.B[i] + coupling.B[i] / 0.25)
        for i in range(3)
    )
    assert run.allowance[-1] <= eps * run.dissipated[-1] * (1.0 + 1e-9) + 1e-15


@settings(max_examples=examples(40), deadline=None)
@given(**closed_loops)
def test_master_is_exactly_passive_with_sampled_harvest(
    seed, hand_target, feedback, channel, coupling, E0, q0, v0
) -> None:
    """Harvesting with B - (h/2)(K1 + K + B^2/M): Theorem 2 with no allowance at all."""
    run = simulate(
        hand_target=hand_target,
        feedback=feedback,
        channel=channel,
        seed=seed,
        duration_s=3.0,
        coupling=coupling,
        E0=E0,
        q0=q0,
        v0=v0,
        harvest_B=derated(coupling),
    )
    assert run.exact_margin.min() >= -1e-12


def test_sampled_harvest_damping_at_spec_gains() -> None:
    c = CouplingParams()
    B_s = sampled_harvest_damping(c.B, c.K1, c.K, 0.25, DT)
    assert B_s == (3.9365, 3.9365, 3.9365)  # 4 - 0.00025 (40 + 150 + 64)
    eps = DT / 2 * ((c.K1[0] + c.K[0]) / c.B[0] + c.B[0] / 0.25)
    assert math.isclose(eps, 0.015875) and math.isclose(1.0 - B_s[0] / 4.0, eps)


def test_sampled_harvest_damping_rejects_an_active_sampled_coupling() -> None:
    with pytest.raises(ValueError, match="B"):
        sampled_harvest_damping((0.01, 4.0, 4.0), (40.0,) * 3, (150.0,) * 3, 0.25, DT)
    with pytest.raises(ValueError, match="dt_s"):
        sampled_harvest_damping((4.0,) * 3, (40.0,) * 3, (150.0,) * 3, 0.25, 0.0)
    with pytest.raises(ValueError, match="mass_kg"):
        sampled_harvest_damping((4.0,) * 3, (40.0,) * 3, (150.0,) * 3, -1.0, DT)


def test_pump_adversary_gets_the_sampled_data_leak_unless_harvest_is_derated() -> None:
    """y = q + 5 cm along q', fed back at 2 kHz without delay, while the hand wiggles at 2 Hz:
    PSPM modulates nearly every sample and E sits at 0. Harvesting with B, the adversary
    extracts more than E(0) + S(0) and keeps going (about 1 mJ/s here, within the allowance);
    harvesting with `sampled_harvest_damping`, never more than E(0) + S(0)."""
    common = dict(
        hand_target=waves([((0.02, 0.0, 0.0), 2.0, 0.0)]),
        feedback=pump(0.05),
        channel=Channel(0.0, 0.0, 0.0, 0.0, 1),
        seed=1,
        duration_s=40.0,
    )
    spec = simulate(**common)
    budget = spec.E0 + spec.stored0
    assert spec.modulated > 0.99 * spec.receptions
    assert spec.margin.min() >= 0.0
    ten_s = round(10.0 / DT) - 1
    assert spec.work[-1] < -budget - 0.03  # well past the budget at 40 s ...
    assert spec.work[-1] < spec.work[ten_s] - 0.03  # ... and still falling
    exact = simulate(**common, harvest_B=derated(CouplingParams()))
    assert exact.modulated > 0.99 * exact.receptions
    assert exact.exact_margin.min() >= 0.0
    assert exact.work.min() < -0.8 * budget  # the adversary does take most of the budget


SPEC_53A = Channel(0.02, 0.05, 0.5962, 0.0, 4)  # 20-50 ms, 59.62 % loss, y at 500 Hz
SPEC_53B = Channel(0.4, 0.6, 0.8124, 0.0, 4)  # 400-600 ms, 81.24 % loss, y at 500 Hz


@pytest.mark.parametrize(
    ("name", "feedback", "channel", "wiggle_Hz", "without_pspm_below_J"),
    [
        ("position echo over the 5.3b channel", echo(1.0), SPEC_53B, 1.2, -0.3),
        ("velocity lead over the 5.3a channel", lead(0.1), SPEC_53A, 1.0, -0.6),
    ],
)
def test_without_pspm_delayed_feedback_makes_the_master_active(
    name, feedback, channel, wiggle_Hz, without_pspm_below_J
) -> None:
    """The default device (12 N limit, wall), a 2 cm wiggle, 20 s. Without PSPM (ybar = y)
    the operator keeps receiving energy, W falls far below -E(0) and keeps falling; with PSPM
    on the same schedule W stays above the bound, E is used up and the modulation is seen."""
    common = dict(
        hand_target=waves([((0.02, 0.0, 0.0), wiggle_Hz, 0.0)]),
        feedback=feedback,
        channel=channel,
        seed=3,
        duration_s=20.0,
        device=StylusParams(),
    )
    raw = simulate(**common, use_pspm=False)
    ten_s = round(10.0 / DT) - 1
    assert raw.work[-1] < without_pspm_below_J < -5.0 * raw.E0
    assert raw.work[-1] < raw.work[ten_s] - 0.1
    pspm = simulate(**common)
    assert pspm.max_tau_N < StylusParams().force_limit_N  # (28) unsaturated: Theorem 2 applies
    assert pspm.margin.min() >= 0.0
    assert pspm.work.min() > -(pspm.E0 + pspm.stored0) - 0.02
    assert min(pspm.energies) == 0.0
    assert pspm.modulated > 0.3 * pspm.receptions
