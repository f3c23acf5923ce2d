"""PNG figures of configuration maps and planned table motions (matplotlib, Agg).

``plot_map`` is the reusable picture of a map (location index across, table angle
up, grey level = f_R, black = forbidden) with any paths drawn over it; the angle
wrap is handled by breaking a path's line where it crosses 0/360 deg.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scancell.units import rad_to_deg  # noqa: E402

PATH_COLOURS = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:cyan"]


def _wrapped_line(theta_deg):
    """Angles in [0, 360) with NaN inserted where the path wraps, so lines break there."""
    wrapped = np.mod(theta_deg, 360.0)
    jumps = np.abs(np.diff(wrapped)) > 180.0
    x = np.arange(len(wrapped), dtype=float)
    if not jumps.any():
        return x, wrapped
    at = np.flatnonzero(jumps) + 1
    return np.insert(x, at, np.nan), np.insert(wrapped, at, np.nan)


def plot_map(cmap, paths=None, file=None, title: str | None = None, ax=None, pauses=True):
    """Draw ``cmap``; ``paths`` is a dict name -> TableTrajectory or theta array (rad).

    Writes a PNG to ``file`` when given (returns the path), else returns the axes.
    Pauses of a TableTrajectory are marked with a cross.
    """
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(10, 4.5))
    n_ang, n_loc = cmap.values.shape
    d = rad_to_deg(cmap.d_theta)
    image = ax.imshow(cmap.values, cmap="gray", vmin=0.0, vmax=1.0, origin="lower", aspect="auto",
                      interpolation="nearest", extent=(-0.5, n_loc - 0.5, -d / 2, 360.0 - d / 2))
    ax.figure.colorbar(image, ax=ax, pad=0.01, fraction=0.04, label="f_R (0 = forbidden, 1 = free)")
    _time_axis(ax, cmap.dt, top_label="time [s]", to_top=lambda k: k * cmap.dt, to_bottom=lambda s: s / cmap.dt)
    for i, (name, path) in enumerate((paths or {}).items()):
        theta = getattr(path, "theta", path)
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        x, y = _wrapped_line(rad_to_deg(np.asarray(theta, dtype=float)))
        ax.plot(x, y, color=colour, lw=1.4, label=name)
        steps = list(getattr(path, "pauses", ())) if pauses else []
        if steps:
            k = np.asarray(steps) + 1
            ax.plot(k, np.mod(rad_to_deg(np.asarray(theta)[k]), 360.0), "x", color=colour, ms=6)
    ax.set_xlabel("location (time step)")
    ax.set_ylabel("table angle [deg]")
    ax.set_ylim(-d / 2, 360.0 - d / 2)
    if paths:
        ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    if own and file is not None:
        return _save(fig, file)
    return ax


def _time_axis(ax, dt, top_label, to_top, to_bottom):
    """A second x axis on top: the same samples in other units (time <-> location)."""
    if dt and dt > 0:
        top = ax.secondary_xaxis("top", functions=(to_top, to_bottom))
        top.set_xlabel(top_label, fontsize=9)
    return ax


def _save(fig, file):
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)
    return file


def plot_motion(trajectories: dict, file, title: str | None = None):
    """theta(t), omega(t), a(t) of each trajectory (the paper's Fig. 7), in degrees,
    over time in seconds (the location index on a second axis on top)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    dt = 0.0
    for i, (name, tr) in enumerate(trajectories.items()):
        c = PATH_COLOURS[i % len(PATH_COLOURS)]
        t = tr.times
        dt = tr.dt
        axes[0].plot(t, rad_to_deg(tr.theta), color=c, label=name)
        axes[1].plot(t, rad_to_deg(tr.omega), color=c)
        axes[2].step(t[:-1], rad_to_deg(tr.accel), where="post", color=c)
    axes[0].set_ylabel("angle [deg]")
    axes[1].set_ylabel("speed [deg/s]")
    axes[2].set_ylabel("accel. [deg/s²]")
    axes[2].set_xlabel("time [s]")
    _time_axis(axes[0], dt, top_label="location", to_top=lambda s: s / dt, to_bottom=lambda k: k * dt)
    axes[0].legend(fontsize=8)
    fig.suptitle(title or "table motion: angle, speed and acceleration of each plan")
    return _save(fig, file)


def plot_rays(cmap, traj, file, steps=None, title: str | None = None):
    """The rays Ray Shooting shot at a few steps (the paper's Fig. 8), best ray bold,
    one panel per step, recorded in ``traj.info['rays']``."""
    rays = traj.info.get("rays", {})
    steps = sorted(rays) if steps is None else [s for s in steps if s in rays]
    if not steps:
        raise ValueError("trajectory has no recorded rays (plan with record_rays=...)")
    fig, axes = plt.subplots(len(steps), 1, figsize=(10, 3.2 * len(steps)), squeeze=False)
    for ax, k in zip(axes[:, 0], steps):
        r = rays[k]
        plot_map(cmap, {"planned": traj}, ax=ax, pauses=False)
        best = int(np.argmin(r["costs"]))
        h = r["angles"].shape[1]
        for i, ang in enumerate(r["angles"]):
            x, y = _wrapped_line(rad_to_deg(np.concatenate([[r["theta0"]], ang])))
            ax.plot(x + k, y, color="yellow" if i == best else "tab:orange",
                    lw=2.0 if i == best else 0.7, alpha=1.0 if i == best else 0.8)
        lo, hi = max(0, k - 3 * h), min(cmap.n_locations, k + 3 * h)
        ax.set_xlim(lo - 0.5, hi - 0.5)
        ax.set_title(f"rays at step {k} (best: yellow)" if title is None else f"{title}: step {k}")
    return _save(fig, file)
