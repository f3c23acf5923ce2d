"""The cylindrical view of a configuration map: the angle axis wraps, so the map is
drawn on a cylinder (table angle around, location index up), paths over it."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scancell.atomic import atomic_path  # noqa: E402
from scancell.planning.plots import PATH_COLOURS  # noqa: E402


def plot_map_cylinder(cmap, paths=None, file=None, title: str | None = None, views=((25, -60), (25, 120))):
    """Two 3D views (front and back) of the map on a cylinder; ``paths`` as in plot_map."""
    A, n = cmap.values.shape
    # At most 180 x 90 facets: a 3D surface costs ~0.1 ms a facet to draw.
    ia = np.unique(np.linspace(0, A, min(A, 180) + 1).astype(int))
    th = ia * cmap.d_theta
    j = np.linspace(0, n - 1, min(n, 90))
    T, J = np.meshgrid(th, j, indexing="ij")
    jj = np.rint(j).astype(int)
    V = cmap.values[ia % A][:, jj]
    colours = plt.cm.gray(V)
    fig = plt.figure(figsize=(11, 5.2))
    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        ax.plot_surface(np.cos(T), np.sin(T), J, facecolors=colours, rstride=1, cstride=1,
                        linewidth=0, antialiased=False, shade=False)
        for c, (name, p) in enumerate((paths or {}).items()):
            theta = np.asarray(getattr(p, "theta", p), dtype=float)
            idx = np.arange(len(theta))
            r = 1.01
            ax.plot(r * np.cos(theta), r * np.sin(theta), idx, color=PATH_COLOURS[c % len(PATH_COLOURS)],
                    lw=1.5, label=name)
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1, 1, 1.6))
        ax.set_axis_off()
        ax.set_title(f"azimuth {azim} deg", fontsize=9)
        if paths and k == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(title or "configuration map on its cylinder (angle around, location index up; black = forbidden)",
                 fontsize=10)
    fig.tight_layout()
    scale = plt.cm.ScalarMappable(cmap="gray", norm=plt.Normalize(0.0, 1.0))
    fig.colorbar(scale, ax=fig.axes, shrink=0.6, pad=0.02, label="f_R (0 = forbidden, 1 = free)")
    if file is None:
        return fig
    file = Path(file)
    with atomic_path(file) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return file
