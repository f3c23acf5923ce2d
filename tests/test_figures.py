"""Figures say what they show: the map's f_R colour scale, motion over seconds with the
locations on a second axis, a title, and a 3-D cloud whose z label clears its ticks."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scancell.planning import plots  # noqa: E402
from scancell.planning.random_maps import random_map  # noqa: E402
from scancell.planning.ray_shooting import plan_ray_shooting  # noqa: E402


def _map():
    r = random_map(1)
    cmap = r[0] if isinstance(r, tuple) else r
    return cmap, plan_ray_shooting(cmap, float(cmap.angles[np.argmax(cmap.values[:, 0])]), 0.0)


def test_map_has_an_f_R_colour_scale_and_a_time_axis():
    cmap, traj = _map()
    fig, ax = plt.subplots()
    plots.plot_map(cmap, {"ray shooting": traj}, ax=ax)
    bars = [a for a in fig.axes if a is not ax and "f_R" in a.get_ylabel()]
    assert bars, [a.get_ylabel() for a in fig.axes]
    assert bars[0].get_ylim() == (0.0, 1.0)
    tops = [c for c in ax.child_axes if c.get_xlabel() == "time [s]"]
    assert tops and np.isclose(tops[0]._functions[0](10.0), 10.0 * cmap.dt)
    plt.close(fig)


def test_motion_plot_is_over_seconds_with_locations_on_top_and_titled(monkeypatch):
    cmap, traj = _map()
    monkeypatch.setattr(plots, "_save", lambda fig, file: fig)
    fig = plots.plot_motion({"ray shooting": traj}, "unused.png")
    bottom = fig.axes[2]
    assert bottom.get_xlabel() == "time [s]"
    x = bottom.lines[0].get_xdata() if bottom.lines else fig.axes[0].lines[0].get_xdata()
    assert np.isclose(np.max(fig.axes[0].lines[0].get_xdata()), (traj.n - 1) * traj.dt)
    tops = [c for c in fig.axes[0].child_axes if c.get_xlabel() == "location"]
    assert tops and np.isclose(tops[0]._functions[0](traj.dt * 7), 7.0)
    assert fig._suptitle is not None and fig._suptitle.get_text()
    assert len(x) > 0
    plt.close(fig)


def test_cloud_plot_z_label_is_clear_of_its_ticks(monkeypatch, tmp_path):
    from scancell.scanning import evaluation as scanning
    from scancell.scanning.point_cloud import PointCloud

    captured = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: captured.append(fig))
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.06, 0.06, 500), rng.uniform(-0.06, 0.06, 500), rng.uniform(0, 0.15, 500)])
    scanning.plot_cloud(PointCloud(pts, np.tile([0, 0, 1.0], (500, 1)), np.zeros(500, dtype=int)), tmp_path / "c.png")
    (fig,) = captured
    ax3 = fig.axes[0]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    label = ax3.zaxis.label.get_window_extent(renderer)
    ticks = [t.label1.get_window_extent(renderer) for t in ax3.zaxis.get_major_ticks() if t.label1.get_text()]
    assert ticks and not any(label.overlaps(b) for b in ticks)
    real_close(fig)
