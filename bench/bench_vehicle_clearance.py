"""The vehicle's own clearance under the most hostile in-bounds operator (the red team's attack).

On `slave_tick` itself, in virtual time, at 1 kHz, with the paper task's column: the stylus held
at full reach (q_max, the bound the slave clamps to) straight at the column's axis, aimed from
the vehicle's published position, for 1.5 s; then half the reach inward and half sideways, the
sideways part flipping at 1.5 Hz. Started on the ground (at rest at (-1.5, 0, 0), the stylus
also asking for a climb) and in the air (1 m up), at the scenario's eta and at the largest eta
the slave accepts. Also: the stylus pushed straight down from 1 m (touchdown speed) and the
mass estimate after it; the stylus pumped up and down (`--waves` seeded square waves of the
vertical reach from the ground and the air, with wrong initial mass estimates), with the
touchdown guard and without it, and with the dynamic plant (motor lag); and `--takeoffs` seeded
takeoffs from rest beneath a sphere, at full climb, with wrong initial mass estimates (the
second red team's case).

    .venv/bin/python bench/bench_vehicle_clearance.py [--seconds 8] [--waves 100] [--takeoffs 100]

Prints, per case, the least clearance of the vehicle and of its virtual point (mm from the
column's surface), the largest |x - p| (mm), the touchdown speed (m/s) and the final mass
estimate (kg).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import random
import statistics
from collections.abc import Iterator

import slave.leash
import slave.tick
from quadteleop.compose import build_slave
from slave.leash import TRAIL_M
from slave.plant import make_plant
from slave.potential import PotentialSum, SphereObstacle, check_proposition1, potential_clearance
from slave.tick import SlaveTickParams, eta_ceiling, slave_tick, slave_tick_init, with_laws
from world.scenario import load_scenario


def attack(
    p: SlaveTickParams, start: tuple[float, float, float], seconds: float
) -> dict[str, float]:
    """The clearance attack from `start`; the column is at the origin."""
    q_max = p.laws.q_max_m
    s = slave_tick_init(p, start, 0.8)
    least_x = least_p = math.inf
    leash = 0.0
    n = round(seconds / p.dt_s)
    # from the ground, the stylus also asks for a climb (15 % of the reach, just beyond the
    # takeoff's ask), or the vehicle stays down
    up = 0.15 if start[2] >= 0.0 else 0.0
    across = math.sqrt(1.0 - up * up)
    for k in range(n):
        t = k * p.dt_s
        x = s.laws[0].vehicle.x
        r = math.hypot(x[0], x[1]) or 1.0
        inward = (-x[0] / r, -x[1] / r)
        side = (-inward[1], inward[0])
        if t < 1.5:
            a = across * q_max
            q = (a * inward[0], a * inward[1], -up * q_max)
        else:
            sign = 1.0 if math.sin(2.0 * math.pi * 1.5 * t) >= 0.0 else -1.0
            a = 0.5 * across * q_max
            q = (a * inward[0] + sign * a * side[0], a * inward[1] + sign * a * side[1],
                 -up * q_max)  # fmt: skip
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        least_x = min(least_x, potential_clearance(p.laws.potential, out.vehicles[0].x))
        least_p = min(least_p, potential_clearance(p.laws.potential, out.refs[0].p_m))
        leash = max(leash, out.tracking_error_m)
    return {"vehicle_mm": 1e3 * least_x, "vp_mm": 1e3 * least_p, "leash_mm": 1e3 * leash}


def touchdown(p: SlaveTickParams, seconds: float = 4.0) -> dict[str, float]:
    """The stylus pushed straight down at full reach from 1 m up, far from the column."""
    q_max = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, -1.0), 0.8)
    speed = 0.0
    for k in range(round(seconds / p.dt_s)):
        s, out = slave_tick(p, s, k, k % 2 == 0, (0.0, 0.0, q_max))
        v = out.vehicles[0]
        if v.x[2] > -0.005:  # within 5 mm of the ground: the impact speed
            speed = max(speed, v.v[2])
    return {"touchdown_mps": speed, "mass_kg": s.laws[0].ctrl.mass_kg}


def pumped(p: SlaveTickParams, seed: int, seconds: float = 8.0) -> float:
    """The vehicle's touchdown speed (m/s) under one seeded square wave of the vertical reach:
    frequency 0.3-3 Hz, 50-100 % of q_max, duty 30-90 %, a horizontal part, from the ground or
    up to 1 m, with an initial mass estimate of 0.6-1.0 kg (the vehicle weighs 0.8)."""
    rng = random.Random(seed)
    f = rng.choice([0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0])
    reach, duty, phase = rng.uniform(0.5, 1.0), rng.uniform(0.3, 0.9), rng.random()
    side = rng.choice([0.0, 0.0, 0.2, 0.5])
    height = rng.choice([0.0, 0.1, 0.3, 0.6, 1.0])
    q_max = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, -height), rng.choice([0.6, 0.7, 0.8, 0.9, 1.0]))
    speed = 0.0
    for k in range(round(seconds / p.dt_s)):
        down = 1.0 if (f * k * p.dt_s + phase) % 1.0 < duty else -1.0
        s, out = slave_tick(p, s, k, k % 2 == 0, (side * q_max, 0.0, down * reach * q_max))
        if out.vehicles[0].x[2] > -0.005:
            speed = max(speed, out.vehicles[0].v[2])
    return speed


def pump_report(p: SlaveTickParams, waves: int) -> str:
    speeds = sorted(pumped(p, seed) for seed in range(waves))
    over = sum(v > p.laws.leash.touchdown_mps for v in speeds)
    return (
        f"median {statistics.median(speeds):.2f}, max {speeds[-1]:.2f} m/s, "
        f"{over} of {waves} above {p.laws.leash.touchdown_mps:g}"
    )


def takeoff(seed: int, seconds: float = 4.0) -> dict[str, float]:
    """One seeded takeoff under a sphere (the second red team's case, randomised): a sphere
    0.3-1 m in radius, its influence 0.2-1 m beyond and ending 0.05-0.5 m above the ground,
    gain 1e2-1e6, at the eta ceiling; the vehicle at rest beneath it (up to 0.8 radii off its
    axis) with an initial mass estimate of 0.6-1.0 kg (0.8 true), mixed or dynamic plant; the
    stylus at full climb, with a sideways square wave of 0-50 %. Returns the vehicle's least
    clearance against the stated bound (the VP's promise less leash and trail, mm), the mass
    estimate after the lift-off (kg), or {} when the slave refuses the layout."""
    rng = random.Random(seed)
    radius, reach = rng.uniform(0.3, 1.0), rng.uniform(0.2, 1.0)
    centre_z = -(radius + reach + rng.uniform(0.05, 0.5))
    off, az = rng.uniform(0.0, 0.8) * radius, rng.uniform(0.0, 2.0 * math.pi)
    sphere = SphereObstacle((0.0, 0.0, centre_z), radius, radius + reach, 10 ** rng.uniform(2, 6))
    base = build_slave(load_scenario("paper-task"))
    plant = make_plant(rng.choice(["mixed", "dynamic"]), base.laws.plant.mass_kg)
    laws = base.laws._replace(potential=PotentialSum((sphere,)), plant=plant)
    try:
        eta = eta_ceiling(laws)
        p = with_laws(base, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))
    except ValueError:
        return {}
    q_max, pot = p.laws.q_max_m, p.laws.potential
    bound = check_proposition1(pot, eta, q_max) - p.laws.leash.length_m - slave.leash.TRAIL_M
    side, f = rng.choice([0.0, 0.0, 0.25, 0.5]), rng.choice([0.5, 1.0, 2.0])
    s = slave_tick_init(p, (off * math.cos(az), off * math.sin(az), 0.0), rng.uniform(0.6, 1.0))
    least, mass = math.inf, math.nan
    for k in range(round(seconds / p.dt_s)):
        sg = 1.0 if math.sin(2.0 * math.pi * f * k * p.dt_s) >= 0.0 else -1.0
        grounded = s.laws[0].vehicle.x[2] >= 0.0
        s, out = slave_tick(p, s, k, k % 2 == 0, (side * sg * q_max, 0.0, -q_max))
        if grounded and s.laws[0].vehicle.x[2] < 0.0 and math.isnan(mass):
            mass = s.laws[0].ctrl.mass_kg
        least = min(least, potential_clearance(pot, out.vehicles[0].x))
    return {"margin_mm": 1e3 * (least - bound), "mass_kg": mass}


def takeoff_report(n: int) -> str:
    runs = [r for r in (takeoff(seed) for seed in range(n)) if r]
    margins = sorted(r["margin_mm"] for r in runs)
    masses = [r["mass_kg"] for r in runs if not math.isnan(r["mass_kg"])]
    below = sum(m < 0.0 for m in margins)
    lift = f", mass after lift-off {min(masses):.3f}-{max(masses):.3f} kg" if masses else ""
    return (
        f"{len(runs)} accepted layouts: margin over the stated bound min {margins[0]:+.1f} mm, "
        f"median {statistics.median(margins):+.1f} mm, {below} below it{lift}"
    )


@contextlib.contextmanager
def unguarded() -> Iterator[None]:
    """The slave without its touchdown guard (CPython only: the bench's ticks are not compiled),
    to measure what the guard buys in the same run."""
    guard = slave.leash.touchdown_guard_N
    setattr(slave.tick, "touchdown_guard_N", lambda *args: 0.0)  # noqa: B010
    try:
        yield
    finally:
        setattr(slave.tick, "touchdown_guard_N", guard)  # noqa: B010


def hops(p: SlaveTickParams, seconds: float = 15.0) -> str:
    """A fifth red team's attack: the stylus at 0.8 q_max toward the column's axis with a 4 Hz
    vertical square wave (a climb asked, then a dive), from the ground and from 1 m up; the
    least vehicle clearance beyond the stated bound (promise - length - trail)."""
    qm, pot = p.laws.q_max_m, p.laws.potential
    eta = p.laws.vp.eta_per_s
    bound = check_proposition1(pot, eta, qm) - p.laws.leash.length_m - TRAIL_M
    out = []
    for z0 in (0.0, -1.0):
        s = slave_tick_init(p, (-0.67 * 0.7071, -0.67 * 0.7071, z0), 0.8)
        least = math.inf
        for k in range(round(seconds / p.dt_s)):
            x = s.laws[0].vehicle.x
            r = math.hypot(x[0], x[1])
            vz = -0.2 if (k * p.dt_s) % 0.25 < 0.125 else 0.5
            q = (-0.8 * qm * x[0] / r, -0.8 * qm * x[1] / r, vz * qm)
            s, o = slave_tick(p, s, k, k % 2 == 0, q)
            least = min(least, potential_clearance(pot, o.vehicles[0].x))
        out.append(f"{'ground' if z0 == 0.0 else 'air'} {1e3 * (least - bound):+.1f} mm")
    return "margin " + ", ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--waves", type=int, default=100, help="square waves per eta (default 100)")
    ap.add_argument("--takeoffs", type=int, default=100, help="takeoffs under spheres (100)")
    args = ap.parse_args()
    print(f"takeoff under a sphere: {takeoff_report(args.takeoffs)}")
    scn = load_scenario("paper-task")
    base = build_slave(scn)
    top = eta_ceiling(base.laws)
    for eta in (base.laws.vp.eta_per_s, top):
        vp = base.laws.vp._replace(eta_per_s=eta)
        p = with_laws(base, base.laws._replace(vp=vp))
        for where, start in (("ground", (-1.5, 0.0, 0.0)), ("air", (-1.5, 0.0, -1.0))):
            r = attack(p, start, args.seconds)
            print(
                f"eta {eta:6.2f}  {where:6s}  vehicle clearance {r['vehicle_mm']:8.1f} mm  "
                f"VP {r['vp_mm']:7.1f} mm  largest |x - p| {r['leash_mm']:7.1f} mm"
            )
        d = touchdown(p)
        print(
            f"eta {eta:6.2f}  stylus down: touchdown {d['touchdown_mps']:.2f} m/s, "
            f"mass estimate after {d['mass_kg']:.3f} kg (true 0.8)"
        )
        print(f"eta {eta:6.2f}  stylus pumped: touchdown {pump_report(p, args.waves)}")
        dyn_laws = p.laws._replace(plant=make_plant("dynamic", p.laws.plant.mass_kg))
        e_dyn = min(eta, eta_ceiling(dyn_laws))  # its VP is held slower (slave.tick)
        dyn = with_laws(p, dyn_laws._replace(vp=dyn_laws.vp._replace(eta_per_s=e_dyn)))
        print(f"eta {e_dyn:6.2f}  the same, dynamic plant: {pump_report(dyn, args.waves)}")
        for plant in ("mixed", "dynamic"):
            h = p if plant == "mixed" else dyn
            print(f"eta {h.laws.vp.eta_per_s:6.2f}  hops at the column, {plant}: {hops(h)}")
        with unguarded():
            print(f"eta {eta:6.2f}  the same without the guard: {pump_report(p, args.waves)}")


if __name__ == "__main__":
    main()
