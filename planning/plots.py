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
    from scancell.atomic import atomic_path

    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    with atomic_path(file) as tmp:  # no half-written PNG
        fig.savefig(tmp, dpi=110, format="png")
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
    one panel per step, recorded in ``traj.info['rays']``; each ray is drawn only up
    to where it dies (its first location on black)."""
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
        alive = cmap.inrange(r["angles"], np.arange(k + 1, k + 1 + h)[None, :])
        for i, ang in enumerate(r["angles"]):
            n_alive = h if alive[i].all() else int(np.argmin(alive[i]))
            x, y = _wrapped_line(rad_to_deg(np.concatenate([[r["theta0"]], ang[:n_alive]])))
            ax.plot(x + k, y, color="yellow" if i == best else "tab:orange",
                    lw=2.0 if i == best else 0.7, alpha=1.0 if i == best else 0.8)
            if n_alive < h:  # where it dies
                ax.plot(x[-1] + k, y[-1], "x", color="tab:red", ms=4)
        lo, hi = max(0, k - 2 * h), min(cmap.n_locations, k + 3 * h)
        ax.set_xlim(lo - 0.5, hi - 0.5)
        ax.set_title(f"rays at step {k} (best: yellow; x: where a ray hits black)" if title is None
                     else f"{title}: step {k}")
    return _save(fig, file)


def plot_motion_side_by_side(trajectories: dict, file, title: str | None = None):
    """Fig. 7: angle, speed and acceleration of each trajectory in its own column
    (each with its own scale), time in seconds; pauses marked."""
    n = len(trajectories)
    fig, axes = plt.subplots(3, n, figsize=(4.2 * n, 7), sharex=True, squeeze=False)
    for c, (name, tr) in enumerate(trajectories.items()):
        col = PATH_COLOURS[c % len(PATH_COLOURS)]
        t = tr.times
        axes[0, c].plot(t, rad_to_deg(tr.theta), color=col)
        axes[1, c].plot(t, rad_to_deg(tr.omega), color=col)
        axes[2, c].step(t[:-1], rad_to_deg(tr.accel), where="post", color=col)
        for k in tr.pauses:
            for r in range(3):
                axes[r, c].axvline(t[k], color="k", ls=":", lw=0.8)
        axes[0, c].set_title(name + (f" ({len(tr.pauses)} pause{'s' if len(tr.pauses) != 1 else ''})"
                                     if tr.pauses else ""))
        axes[2, c].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("angle [deg]")
    axes[1, 0].set_ylabel("speed [deg/s]")
    axes[2, 0].set_ylabel("accel. [deg/s²]")
    if title:
        fig.suptitle(title)
    return _save(fig, file)


def plot_firmware_profile(file, vmax_deg_s: float = 30.0, amax_deg_s2: float = 60.0):
    """Fig. 4: the firmware's composite speed profile.  A move to 90 deg, then, 1.8 s
    in, a new target behind the table (20 deg): the firmware brakes, comes back and
    stops on it, one trapezoid after the other (``hardware.firmware.plan_trapezoid``)."""
    from scancell.hardware.firmware import eval_profile, plan_trapezoid

    vmax, amax = np.deg2rad(vmax_deg_s), np.deg2rad(amax_deg_s2)
    first = plan_trapezoid(0.0, 0.0, np.deg2rad(90.0), vmax, amax)
    t_switch = 1.8
    x1, v1, _ = eval_profile(first, t_switch)
    second = plan_trapezoid(x1, v1, np.deg2rad(20.0), vmax, amax)
    t1 = np.linspace(0.0, first[-1][0] + 0.3, 400)
    t2 = np.linspace(0.0, second[-1][0] + 0.3, 400)
    a = np.array([eval_profile(first, x) for x in t1])
    b = np.array([eval_profile(second, x) for x in t2])
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax0.plot(t1, rad_to_deg(a[:, 1]), color="0.6", ls="--", label="first trapezoid (to 90 deg)")
    comp_t = np.concatenate([t1[t1 < t_switch], t_switch + t2])
    comp = np.concatenate([a[t1 < t_switch], b])
    ax0.plot(comp_t, rad_to_deg(comp[:, 1]), color="tab:blue", label="composite profile (new target 20 deg at 1.8 s)")
    ax0.axvline(t_switch, color="k", ls=":", lw=0.8)
    ax0.set_ylabel("speed [deg/s]")
    ax0.legend(fontsize=8)
    ax1.plot(t1, rad_to_deg(a[:, 0]), color="0.6", ls="--")
    ax1.plot(comp_t, rad_to_deg(comp[:, 0]), color="tab:blue")
    ax1.set_ylabel("angle [deg]")
    ax1.set_xlabel("time [s]")
    ax0.set_title(f"firmware motion profile (Fig. 4): |v| <= {vmax_deg_s:g} deg/s, |a| = {amax_deg_s2:g} deg/s²")
    return _save(fig, file)


def plot_joint_factor(file, exponents=(0.05, 0.2, 0.5, 1.0, 2.0)):
    """Fig. 5: Eq. 1's shape, f_j = sin(pi s)^e over the joint's range s in [0, 1]
    (``value.joint_range_factor`` with one joint moving, the others mid-range)."""
    from scancell.models import cell as C
    from scancell.planning.value import joint_range_factor

    s = np.linspace(-0.05, 1.05, 441)
    mid = 0.5 * (C.JOINT_LOWER + C.JOINT_UPPER)
    q = np.tile(mid, (len(s), 1))
    q[:, 0] = C.JOINT_LOWER[0] + s * (C.JOINT_UPPER[0] - C.JOINT_LOWER[0])
    fig, ax = plt.subplots(figsize=(7, 4))
    for e in exponents:
        ax.plot(s, joint_range_factor(q, e), label=f"e = {e:g}" + (" (default)" if e == 0.2 else ""))
    ax.set_xlabel("joint position, fraction of its range (0 = lower limit, 1 = upper)")
    ax.set_ylabel("f_j")
    ax.set_title("joint-range factor, Eq. 1 (Fig. 5)")
    ax.legend(fontsize=8)
    return _save(fig, file)


def paper_figures(out_dir) -> list[Path]:
    """Fig. 4, 5, 7 and 8 into ``out_dir``: the firmware's composite profile, Eq. 1's
    shape, the motion of the optimum / Ray Shooting / local maxima on an unseen-style
    reversal map, and Ray Shooting's rays there."""
    from scancell.planning.baselines import plan_local_maxima
    from scancell.planning.optimal import plan_optimal
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.planning.suite_maps import unseen_map

    out = Path(out_dir)
    files = [plot_firmware_profile(out / "fig4_firmware_profile.png"), plot_joint_factor(out / "fig5_joint_factor.png")]
    cmap, theta0 = unseen_map(9102, 360, 480, kind="reversal")
    opt = plan_optimal(cmap, theta0, 0.0)
    # rays where Ray Shooting turns the table (its speed changes sign): entering the
    # corridor through the obstacle and turning back inside it
    rs = plan_ray_shooting(cmap, theta0, 0.0)
    turns = np.flatnonzero(np.diff(np.sign(np.round(rs.omega, 4))) != 0)
    turns = turns[turns > 20][:2]
    steps = sorted({int(k) for k in turns} | {int(turns[0]) + 25} if turns.size else {cmap.n_locations // 2})
    rs = plan_ray_shooting(cmap, theta0, 0.0, record_rays=steps)
    lm = plan_local_maxima(cmap, theta0, 0.0)
    files.append(plot_motion_side_by_side({"optimum": opt, "Ray Shooting": rs, "local maxima": lm},
                                          out / "fig7_motion.png",
                                          title="table motion on an unseen-style reversal map (Fig. 7)"))
    files.append(plot_rays(cmap, rs, out / "fig8_rays.png", title="Ray Shooting rays (Fig. 8)"))
    files.append(plot_map(cmap, {"optimum": opt, "Ray Shooting": rs}, file=out / "fig8_map.png",
                          title="the reversal map: optimum and Ray Shooting"))
    return files
