"""Plots of a run in the manner of the paper's Fig. 4: COM and foot positions desired vs actual,
COM velocity, and COM acceleration desired vs actual (actual by finite differences)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.common.status import MODE_HOLD, MODE_WALK, SUPPORT_LEFT, SUPPORT_RIGHT
from services.scenario.report import LogData


def make_plots(d: LogData, out_dir: Path) -> list[Path]:
    if not d.gt_t:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(d.gt_t)
    com = np.asarray(d.com)
    feet = np.asarray(d.feet)
    ticks = np.asarray(d.gt_tick)
    ct = sorted(k for k in d.ctrl if d.ctrl[k].mode != MODE_HOLD)
    tc = np.asarray(ct) * 1e-3
    com_d = np.asarray([d.ctrl[k].p_world_com_desired for k in ct]) if ct else None
    acc_d = np.asarray([d.ctrl[k].a_world_com_desired for k in ct]) if ct else None
    sw_d = np.asarray([d.ctrl[k].p_world_swing_desired for k in ct]) if ct else None
    walking = np.asarray([d.ctrl[k].mode == MODE_WALK and d.ctrl[k].support in (SUPPORT_LEFT, SUPPORT_RIGHT)
                          for k in ct]) if ct else None

    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, lab in enumerate("xyz"):
        ax = axes[i]
        ax.plot(t, com[:, i], "b", label="com")
        if com_d is not None:
            ax.plot(tc, com_d[:, i], "b--", label="com desired")
        ax.plot(t, feet[:, 0, i], "r", label="left foot")
        ax.plot(t, feet[:, 1, i], "g", label="right foot")
        if sw_d is not None and walking.any():
            s = np.where(walking, sw_d[:, i], np.nan)
            ax.plot(tc, s, "k:", label="swing desired")
        ax.set_ylabel(f"{lab} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7, ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("COM and foot position tracking (ground truth solid, desired dashed)")
    p = out_dir / "tracking_position.png"
    fig.tight_layout()
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)

    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    com_v = np.asarray(d.com_v)
    dt = np.gradient(t) if len(t) > 1 else np.ones_like(t)
    acc = np.gradient(com_v, axis=0) / dt[:, None]
    # smooth the finite-difference acceleration over 20 ms for readability
    k = 20
    if len(acc) > k:
        kernel = np.ones(k) / k
        acc = np.stack([np.convolve(acc[:, i], kernel, mode="same") for i in range(3)], axis=1)
    for i, lab in enumerate("xyz"):
        axes[i, 0].plot(t, com_v[:, i], "b")
        axes[i, 0].set_ylabel(f"{lab}d [m/s]")
        axes[i, 1].plot(t, np.clip(acc[:, i], -3, 3), "b", label="actual (finite diff., capped +-3)")
        if acc_d is not None:
            axes[i, 1].plot(tc, acc_d[:, i], "b--", label="desired")
        axes[i, 1].set_ylabel(f"{lab}dd [m/s^2]")
        for a in axes[i]:
            a.grid(alpha=0.3)
    axes[0, 1].legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle("COM velocity and acceleration")
    fig.tight_layout()
    p = out_dir / "tracking_velocity_acceleration.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    del ticks
    return paths
