"""Figures like the paper's: Figs. 3-9 (flight experiments)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadteleop.flight import FlightResult  # noqa: E402


def _shade_pushes(ax, res: FlightResult) -> None:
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
