"""Figures like the paper's: Figs. 3-9 (flight experiments)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from quadteleop.flight import FlightResult  # noqa: E402
from world.scenario import obstacle_centre, obstacle_kind  # noqa: E402

if TYPE_CHECKING:  # the co-simulation is imported only by those who ran one
    from quadteleop.cosim import TeleopResult
    from world.scenario import Scenario


def _shade_pushes(ax: Axes, res: FlightResult) -> None:
    for i, p in enumerate(res.pushes):
        ax.axvspan(
            p.start_s,
            p.start_s + p.duration_s,
            color="tab:orange",
            alpha=0.25,
            label="hand push" if i == 0 else None,
        )


def flight_figures(res: FlightResult, out_dir: Path) -> list[Path]:
    """3D path, error and mass estimate over time, estimated against true acceleration."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = res.config
    stem = cfg.experiment.replace("-", "_") + ("" if cfg.adapt else "_no_adapt")
    written: list[Path] = []
    alt = -res.x[:, 2]

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(res.x[:, 0], res.x[:, 1], alt, lw=1.0, label="quadrotor")
    if cfg.experiment == "trajectory":
        ax.plot(res.x_ref[:, 0], res.x_ref[:, 1], -res.x_ref[:, 2], "k--", lw=0.8, label="desired")
    else:
        th = np.linspace(0, 2 * np.pi, 200)
        ax.plot(
            0.9 * np.cos(th),
            0.9 * np.sin(th),
            np.full_like(th, 1.0),
            "k--",
            lw=0.8,
            label="limit cycle",
        )
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("altitude [m]")
    ax.set_title(f"{cfg.experiment}: 3D path ({'adaptive' if cfg.adapt else 'no adaptation'})")
    ax.legend(loc="upper left")
    written.append(out_dir / f"{stem}_path3d.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    ylabel = "|x - x_d| [m]" if cfg.experiment == "trajectory" else "|x' - V(x)| [m/s]"
    axes[0].semilogy(res.t, np.maximum(res.error, 1e-7), lw=1.0)
    axes[0].set_ylabel(ylabel)
    _shade_pushes(axes[0], res)
    axes[0].legend(loc="upper right")
    axes[1].plot(res.t, alt, lw=1.0, label="altitude")
    axes[1].axhline(1.0, color="k", ls="--", lw=0.8, label="target")
    axes[1].set_ylabel("altitude [m]")
    axes[1].legend(loc="lower right")
    axes[2].plot(res.t, res.mass, lw=1.0, label="estimate")
    axes[2].axhline(cfg.mass_kg, color="k", ls="--", lw=0.8, label="true mass")
    axes[2].set_ylabel("mass [kg]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="lower right")
    fig.suptitle(f"{cfg.experiment}: error, altitude and mass estimate")
    fig.tight_layout()
    written.append(out_dir / f"{stem}_error_mass.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for i, name in enumerate(("north", "east", "down")):
        axes[i].plot(res.t, res.accel_true[:, i], lw=1.2, label="true")
        axes[i].plot(res.t, res.accel_est[:, i], lw=0.9, ls="--", label="estimate (15)")
        axes[i].set_ylabel(f"{name} [m/s²]")
        _shade_pushes(axes[i], res)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{cfg.experiment}: estimated against true acceleration")
    fig.tight_layout()
    written.append(out_dir / f"{stem}_acceleration.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def force_figure(res: TeleopResult) -> Figure:
    """The felt force (its norm, with the obstacle touches dashed and the goals reached
    dotted, each named), its NED components, and the clearance to the obstacle on an axis
    from 0 that holds all of it."""
    S = res.series
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    fn = np.linalg.norm(S["f"], axis=1)
    top = float(fn.max()) if fn.size else 1.0
    axes[0].plot(S["t"], fn, lw=0.8, label="|f| felt")
    touched = reached = False
    for t_ev, label in res.events:
        if label.startswith("touch"):
            axes[0].axvline(t_ev, color="tab:red", ls="--", lw=0.8,
                            label=None if touched else "obstacle touched")  # fmt: skip
            touched = True
        else:
            axes[0].axvline(t_ev, color="tab:green", ls=":", lw=1.0,
                            label=None if reached else "goal reached")  # fmt: skip
            axes[0].text(t_ev, 0.97 * top, f" {label}", color="tab:green", fontsize=7,
                         rotation=90, ha="left", va="top")  # fmt: skip
            reached = True
    axes[0].set_ylabel("force [N]")
    axes[0].legend(loc="upper left", fontsize=8, bbox_to_anchor=(1.0, 1.0))
    for i, name in enumerate("NED"):
        axes[1].plot(S["t"], S["f"][:, i], lw=0.8, label=f"f_{name}")
    axes[1].set_ylabel("force [N]")
    axes[1].legend(loc="upper left", fontsize=8, bbox_to_anchor=(1.0, 1.0))
    clear = S["clear"]
    finite = clear[np.isfinite(clear)]
    axes[2].plot(S["t"], clear, lw=0.8, color="tab:red")
    axes[2].set_ylabel("clearance [m]")
    axes[2].set_ylim(0.0, 1.05 * float(finite.max()) if finite.size and finite.max() > 0 else 1.0)
    axes[2].set_xlabel("time [s]")
    if not finite.size:
        axes[2].text(0.5, 0.5, "no obstacle", ha="center", va="center",
                     transform=axes[2].transAxes, color="0.4")  # fmt: skip
    fig.suptitle("felt force (obstacle touches dashed, goals dotted) and clearance to the "
                 "obstacle")  # fmt: skip
    fig.tight_layout()
    return fig


def _equal_axes(ax: Any, x: np.ndarray, scn: Scenario) -> None:
    """One metre the same length on every axis (round pads look round): a cube around the
    path, the pads, the obstacles and the start."""
    pts = [np.column_stack([x[:, 0], x[:, 1], -x[:, 2]])] if x.size else []
    pts.append(np.array([[scn.start[0], scn.start[1], -scn.start[2]]]))
    for pad in scn.pads:
        r = pad.radius_m
        pts.append(np.array([[pad.centre[0] - r, pad.centre[1] - r, 0.0],
                             [pad.centre[0] + r, pad.centre[1] + r, 0.0]]))  # fmt: skip
    for ob in scn.obstacles:
        c, r = obstacle_centre(ob), ob.radius_m
        pts.append(np.array([[c[0] - r, c[1] - r, 0.0], [c[0] + r, c[1] + r, 1.5]]))
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    mid, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.1
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(0.0, 2.0 * half)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _draw_world(ax: Any, scn: Scenario) -> None:
    """The obstacles (red outlines) and the pads (green, named) on a 3D axes."""
    th = np.linspace(0, 2 * np.pi, 40)
    for ob in scn.obstacles:
        centre = obstacle_centre(ob)
        if obstacle_kind(ob) == "column":
            for z in np.linspace(0.0, 1.5, 7):
                ax.plot(
                    centre[0] + ob.radius_m * np.cos(th),
                    centre[1] + ob.radius_m * np.sin(th),
                    np.full_like(th, z),
                    color="tab:red",
                    lw=0.6,
                )
        else:
            ax.plot(
                centre[0] + ob.radius_m * np.cos(th),
                centre[1] + ob.radius_m * np.sin(th),
                np.full_like(th, -centre[2]),
                color="tab:red",
                lw=0.8,
            )
    for pad in scn.pads:
        ax.plot(
            pad.centre[0] + pad.radius_m * np.cos(th),
            pad.centre[1] + pad.radius_m * np.sin(th),
            np.zeros_like(th),
            color="tab:green",
            lw=1.5,
        )
        ax.text(pad.centre[0], pad.centre[1], 0.05, pad.name, color="tab:green")


def path_figure(res: TeleopResult, scn: Scenario) -> Figure:
    """The 3D path with the obstacles and pads (a group: every vehicle and the formation's
    centre), as the paper's Fig. 10."""
    S = res.series
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    path = S["x"]
    if "fleet_x" in S:  # a group: every vehicle, its VP, and the formation's centre
        fx, fp = S["fleet_x"], S["fleet_p"]
        for k in range(fx.shape[1]):
            ax.plot(fx[:, k, 0], fx[:, k, 1], -fx[:, k, 2], lw=1.0, label=f"vehicle {k + 1}")
            ax.plot(fp[:, k, 0], fp[:, k, 1], -fp[:, k, 2], "k:", lw=0.5)
        c = fx.mean(axis=1)
        ax.plot(c[:, 0], c[:, 1], -c[:, 2], "k--", lw=0.8, label="formation centre")
        ax.plot([], [], "k:", lw=0.5, label="virtual points")
        path = fx.reshape(-1, 3)
    else:
        ax.plot(path[:, 0], path[:, 1], -path[:, 2], lw=1.0, label="quadrotor")
        ax.plot(S["p"][:, 0], S["p"][:, 1], -S["p"][:, 2], "k:", lw=0.7, label="virtual point")
    _draw_world(ax, scn)
    ax.scatter(
        [scn.start[0]], [scn.start[1]], [-scn.start[2]], color="k", marker="^", label="start"
    )
    # the legend's entries for the drawn outlines (one each, not one per ring)
    if scn.obstacles:
        ax.plot([], [], color="tab:red", lw=0.8, label="obstacle")
    if scn.pads:
        ax.plot([], [], color="tab:green", lw=1.5, label="landing pads")
    _equal_axes(ax, path, scn)
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("altitude [m]")
    ax.locator_params(nbins=5)  # fewer ticks: labels that do not collide
    ax.set_title(f"{scn.name}, channel {res.metrics['channel']}: 3D path")
    ax.legend(loc="upper left", fontsize=8)
    return fig


def teleop_figures(res: TeleopResult, scn: Scenario, out_dir: Path) -> list[Path]:
    """Like the paper's Figs. 10-12: 3D path with obstacle and pads, felt force with the
    obstacle touches, reservoir E(k), and the measured delay and loss."""
    out_dir.mkdir(parents=True, exist_ok=True)
    S = res.series
    tag = f"teleop_{res.metrics['channel']}".replace("/", "_")
    written: list[Path] = []

    fig = path_figure(res, scn)
    written.append(out_dir / f"{tag}_path3d.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig = force_figure(res)
    written.append(out_dir / f"{tag}_force.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(S["t"], S["E"], lw=0.9)
    axes[0].set_ylabel("reservoir E [J]")
    axes[0].set_ylim(bottom=0)
    for key, name, color in (
        ("q", "master→slave", "tab:blue"),
        ("y", "slave→master", "tab:orange"),
    ):
        d = res.delays[key]
        if d.size:
            axes[1].plot(d[:, 0], 1e3 * d[:, 1], ".", ms=1.5, color=color, label=name)
    axes[1].set_ylabel("delay [ms]")
    axes[1].legend(loc="upper right", markerscale=6)
    # Realised loss per second: arrivals (first copies) against the send rate.
    t_end = S["t"][-1] if S["t"].size else 0.0
    bins = np.arange(0.0, t_end + 1.0, 1.0)
    for key, color in (("q", "tab:blue"), ("y", "tab:orange")):
        d = res.delays[key]
        if d.size and bins.size > 1:
            sent_t = d[:, 0] - d[:, 1]
            counts, _ = np.histogram(sent_t, bins)
            rate = scn.rates.q_send_hz if key == "q" else scn.rates.y_send_hz
            axes[2].step(bins[:-1], 1.0 - counts / rate, where="post", color=color, lw=0.9)
    axes[2].set_ylabel("loss rate, per 1 s [-]")
    axes[2].set_ylim(0, 1)
    axes[2].set_xlabel("time [s]")
    fig.suptitle("PSPM reservoir and the channel's realised delay and loss")
    fig.tight_layout()
    written.append(out_dir / f"{tag}_reservoir_channel.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def latency_plot(
    rows: list[dict[str, float]], latencies: dict[str, np.ndarray], title: str
) -> Figure:
    """The per-stage latency of each motion of the hand (stacked bars, one motion per
    integer row, the vehicle's first move marked), its legend beside the bars, not over
    them; and every stream's transport latency (distributions). `rows`:
    `mcaplog.latency_breakdown`, `latencies`: `mcaplog.transport_latencies` (s)."""
    from matplotlib.ticker import MaxNLocator

    from sessions.mcap import STAGES

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    ax = axes[0]
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    for i, r in enumerate(rows):
        left = 0.0
        for (stage, _), c in zip(STAGES, colours, strict=True):
            w = r[stage] * 1e3
            if math.isfinite(w):
                ax.barh(i, w, left=left, color=c, label=stage if i == 0 else None)
                left += w
        veh = r["hand to vehicle"] * 1e3
        if math.isfinite(veh):
            ax.plot([veh], [i], "k|", ms=14, mew=2, label="vehicle moves" if i == 0 else None)
    ax.set_xlabel("time from the hand's motion [ms]")
    ax.set_ylabel("motion of the hand [#]")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if rows:
        ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_title(f"per-stage latency of {len(rows)} motions")
    if rows:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax = axes[1]
    for topic, d in latencies.items():
        if len(d):
            v = np.sort(d * 1e3)
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), lw=1.2, label=f"/{topic} ({len(v)})")
    ax.set_xlabel("receipt - send stamp [ms]")
    ax.set_ylabel("fraction of messages [-]")
    ax.set_title("every message's latency to the recorder")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.grid(alpha=0.3)
    if latencies:
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
