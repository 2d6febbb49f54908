"""The figures of a recorded session (`quadteleop report`): its time series as the
co-simulation's result, for the teleop figures, and its per-stage latency breakdown."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from channel.keys import VEHICLE_STATE_KEYS
from sessions.mcap import SessionLog, latency_breakdown, session_channel, transport_latencies


def _zoh(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    return values[idx]


def clearances(obstacles: Sequence[Any], points: np.ndarray) -> np.ndarray:
    """Each point's least clearance to the obstacles' surfaces, m (inf without obstacles), for
    (..., 3) points at once: the obstacles' own `clearance`, the same arithmetic vectorised
    (a session of a million states of a group of 16 costs seconds, not an hour)."""
    from slave.potential import ColumnObstacle, SphereObstacle

    out = np.full(points.shape[:-1], math.inf)
    for ob in obstacles:
        if isinstance(ob, ColumnObstacle):
            ax, ay = ob.axis_xy_m
            rx, ry = points[..., 0] - ax, points[..., 1] - ay
            c = np.sqrt(rx * rx + ry * ry) - ob.radius_m
        elif isinstance(ob, SphereObstacle):
            cx, cy, cz = ob.centre_m
            rx, ry, rz = points[..., 0] - cx, points[..., 1] - cy, points[..., 2] - cz
            c = np.sqrt(rx * rx + ry * ry + rz * rz) - ob.radius_m
        else:
            c = np.apply_along_axis(lambda p, ob=ob: ob.clearance(tuple(p)), -1, points)
        out = np.minimum(out, c)
    return out


def session_result(log: SessionLog) -> Any:
    """A `TeleopResult` of the session for `teleop_figures`: the vehicle's states' times as
    the time axis (from the first state, s), the master's states held between theirs, the
    goals scored from the vehicle's motion, the relayed samples' latencies as the delays. A
    group: every vehicle's states held at vehicles[0]'s times, the goals scored from the
    formation's centre (as in virtual time), the clearance the least of any vehicle's."""
    from quadteleop.compose import build_task_monitor
    from quadteleop.cosim import TeleopResult

    scn = log.scenario
    vs, ms = log.stream("slave/state"), log.stream("master/state")
    if not len(vs):
        raise ValueError(f"{log.path.name}: no vehicle states recorded (/slave/state)")
    t_abs = vs.send_s
    t0 = float(t_abs[0])
    x, p = vs.vectors("p"), vs.vectors("vp")
    mass = vs.column("mass_kg")
    m_t = ms.send_s
    if len(ms):
        q = _zoh(m_t, ms.vectors("q_m"), t_abs)
        f = _zoh(m_t, ms.vectors("force_N"), t_abs)
        h = _zoh(m_t, ms.vectors("hand_m"), t_abs)
        e = _zoh(m_t, ms.column("energy_J"), t_abs)
    else:
        q = f = h = np.full((len(t_abs), 3), math.nan)
        e = np.full(len(t_abs), math.nan)
    v = vs.vectors("v")
    group: dict[str, np.ndarray] = {}
    if scn.vehicles:
        streams = [vs] + [log.stream(k) for k in VEHICLE_STATE_KEYS[: len(scn.vehicles) - 1]]
        missing = [i for i, s in enumerate(streams) if not len(s)]
        if missing:
            k = missing[0]
            topic = "slave/state" if k == 0 else VEHICLE_STATE_KEYS[k - 1]
            raise ValueError(
                f"{log.path.name}: no states recorded of vehicles[{k}] of the group's "
                f"{len(streams)} (/{topic})"
            )
        fx = np.stack([_zoh(s.send_s, s.vectors("p"), t_abs) for s in streams], axis=1)
        fp = np.stack([_zoh(s.send_s, s.vectors("vp"), t_abs) for s in streams], axis=1)
        fv = np.stack([_zoh(s.send_s, s.vectors("v"), t_abs) for s in streams], axis=1)
        x, p, v = fx.mean(axis=1), fp.mean(axis=1), fv.mean(axis=1)
        fclear = clearances(scn.obstacles, fx)
        group = {"fleet_x": fx, "fleet_p": fp, "fleet_clear": fclear}
        clear = fclear.min(axis=1)
    else:
        clear = clearances(scn.obstacles, x)
    monitor = build_task_monitor(scn)
    for ti, xi, vi in zip(t_abs - t0, x, v, strict=True):
        monitor.score(float(ti), tuple(xi), tuple(vi))
    delays = {}
    for key, topic in (("q", "relay/q"), ("y", "relay/y")):
        s = log.stream(topic)
        delays[key] = np.column_stack([s.recv_s - t0, s.recv_s - s.send_s]).reshape(-1, 2)
    profile, seed, _ = session_channel(log)
    channel = profile.name if profile is not None else "unknown"
    series = {"t": t_abs - t0, "x": x, "p": p, "q": q, "f": f, "E": e, "h": h, "m": mass,
              "clear": clear, **group}  # fmt: skip
    metrics: dict[str, str | float | int | bool | None] = {
        "channel": channel,
        "seed": seed,
        "duration_s": float(t_abs[-1] - t0),
        "goals_reached": len(monitor.events),
        "goals": len(monitor.goals),
        "task_done": monitor.done,
    }
    events = [(ev.t_s, ev.label) for ev in monitor.events]
    return TeleopResult(metrics, events, [], series, delays)


def latency_figure(log: SessionLog, out_dir: Path) -> list[Path]:
    """The per-stage latency of each motion (stacked bars) and every stream's transport
    latency (distributions), as PNG files in `out_dir` (`figures.latency_plot`)."""
    import matplotlib.pyplot as plt

    from quadteleop.figures import latency_plot

    out_dir.mkdir(parents=True, exist_ok=True)
    fig = latency_plot(
        latency_breakdown(log), transport_latencies(log), f"{log.path.name}: latency breakdown"
    )
    path = out_dir / f"{log.path.stem}_latency.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
