"""Scan paths: sequences of probe locations in the table_top (workpiece) frame.

A location is the pose ``X_TP`` of the probe frame P (its measuring point, z_P the
laser's viewing direction, x_P along the laser line) in the table_top frame T.
The probe frame sits ``CellLayout.probe_standoff`` (150 mm) from the flange, the
middle of the probe's 100-200 mm range.  A path's ``standoff`` is the distance
from the flange to the surface along z_P: at 150 mm P lies on the surface; other
values (100-200 mm) put the surface nearer or farther within the range.

Predefined patterns are sized from the workpiece class and its dimensions
(``scancell.models.cell.WORKPIECES``); files are CSV (``x_mm,y_mm,z_mm,yaw_deg,
pitch_deg,roll_deg``, Z-Y-Z Euler angles as in V+, Δt in a header) or NPZ.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scancell import limits, units
from scancell.atomic import atomic_path, write_text
from scancell.models import cell as C
from scancell.models.cell import DEFAULT_LAYOUT
from scancell.npz import array_headers, load_npz
from scancell.planning import kinematics as K

STANDOFF_RANGE = (0.100, 0.200)  # metres, the probe's measuring range from the flange
CSV_COLUMNS = ("x_mm", "y_mm", "z_mm", "yaw_deg", "pitch_deg", "roll_deg")


@dataclass
class ScanPath:
    """n probe poses ``X_TP`` (n, 4, 4) at a time step ``dt`` (s)."""

    X_TP: np.ndarray
    dt: float = 0.2
    standoff: float = 0.150
    name: str = ""
    workpiece: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        X = K.check_transforms(self.X_TP, f"scan path {self.name!r} locations")
        if X.ndim != 3 or X.shape[0] < 1:
            raise ValueError(f"scan path needs (n >= 1, 4, 4) locations, got {X.shape}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"scan path time step dt must be > 0 s, got {self.dt!r}")
        lo, hi = STANDOFF_RANGE
        if not (math.isfinite(self.standoff) and lo - 1e-12 <= self.standoff <= hi + 1e-12):
            raise ValueError(f"probe stand-off must be within {lo * 1e3:g}-{hi * 1e3:g} mm, got {self.standoff * 1e3:g} mm")
        self.X_TP = X
        self.dt = float(self.dt)

    def __len__(self) -> int:
        return self.X_TP.shape[0]

    @property
    def duration(self) -> float:
        return len(self) * self.dt

    def locations(self) -> np.ndarray:
        """(n, 6): x, y, z mm; yaw, pitch, roll deg."""
        return K.transform_to_location(self.X_TP)

    @classmethod
    def from_locations(cls, loc, dt: float = 0.2, **kw) -> "ScanPath":
        return cls(X_TP=K.location_to_transform(np.atleast_2d(loc)), dt=dt, **kw)

    def surface_points(self) -> np.ndarray:
        """(n, 3) the aimed surface points in T: the stand-off along z_P from the flange."""
        shift = self.standoff - DEFAULT_LAYOUT.probe_standoff
        return self.X_TP[:, :3, 3] + shift * self.X_TP[:, :3, 2]

    def rotated(self, phi: float) -> "ScanPath":
        """The same path turned by phi about the table axis."""
        Rz = K.make_transform(K.rot_z(phi), np.zeros(3))
        return ScanPath(Rz @ self.X_TP, self.dt, self.standoff, self.name, self.workpiece, dict(self.meta))

    def placed(self, layout=DEFAULT_LAYOUT) -> "ScanPath":
        """The path made in the part frame O, placed in table_top T by the layout's
        part setup: X_TP = X_TO X_OP (``kinematics.X_TO``).  The default (centred,
        yaw 0) setup returns the path itself."""
        X_TO = K.X_TO(layout)
        if np.array_equal(X_TO, np.eye(4)):
            return self
        meta = dict(self.meta, part_xy=list(map(float, layout.part_xy)), part_yaw=float(layout.part_yaw))
        return ScanPath(X_TO @ self.X_TP, self.dt, self.standoff, self.name, self.workpiece, meta)

    # -- arrays / NPZ ----------------------------------------------------------------
    def to_arrays(self) -> dict:
        return {
            "X_TP": self.X_TP, "dt": np.float64(self.dt), "standoff": np.float64(self.standoff),
            "name": np.str_(self.name), "workpiece": np.str_(self.workpiece),
        }

    @classmethod
    def from_arrays(cls, a: dict) -> "ScanPath":
        return cls(X_TP=np.asarray(a["X_TP"]), dt=float(a["dt"]), standoff=float(a["standoff"]),
                   name=str(a.get("name", "")), workpiece=str(a.get("workpiece", "")))

    def save_npz(self, file) -> Path:
        file = Path(file)
        with atomic_path(file) as tmp:
            np.savez(tmp, **self.to_arrays())
        return file

    @classmethod
    def load_npz(cls, file) -> "ScanPath":
        file = Path(file)
        headers = array_headers(file, "scan path NPZ")
        if "X_TP" in headers and headers["X_TP"][0][:1]:
            limits.check_size(f"{file}: scan path", headers["X_TP"][0][0], "MAX_SCAN_LOCATIONS", "locations")
        with load_npz(file, "scan path NPZ") as data:  # an NPZ, array sizes within limits
            missing = [k for k in ("X_TP", "dt", "standoff") if k not in data]
            if missing:
                raise ValueError(f"{file}: not a scan path NPZ (missing {', '.join(missing)})")
            try:
                return cls.from_arrays({k: data[k] for k in data.files})
            except (ValueError, TypeError) as err:
                raise ValueError(f"{file}: {err}") from None

    # -- CSV -------------------------------------------------------------------------
    def to_csv_text(self) -> str:
        out = io.StringIO()
        out.write(f"# scancell scan path: name={self.name or '-'} workpiece={self.workpiece or '-'}\n")
        out.write(f"# dt_s={self.dt!r} standoff_mm={units.m_to_mm(self.standoff):.9f}\n")
        out.write(",".join(CSV_COLUMNS) + "\n")
        # 1e-9 mm and 1e-9 deg: far below any physical meaning, and coarse enough that
        # file -> path -> file gives the same bytes.
        for row in np.round(self.locations(), 9) + 0.0:  # + 0.0: no "-0.000000000"
            out.write(",".join(f"{v:.9f}" for v in row) + "\n")
        return out.getvalue()

    def save_csv(self, file) -> Path:
        return write_text(file, self.to_csv_text())  # no half-written output

    @classmethod
    def load_csv(cls, file, dt: float | None = None) -> "ScanPath":
        """Reads a CSV scan path; errors name the file, the line and the problem.

        Δt comes from the ``# dt_s=`` header or the ``dt`` argument (which wins)."""
        file = Path(file)
        try:
            size = file.stat().st_size
        except OSError as err:
            raise ValueError(f"{file}: cannot read scan path ({err.strerror})") from None
        limits.check_size(f"{file}: scan path file", size, "MAX_SCAN_PATH_FILE_BYTES", "bytes")
        try:
            text = file.read_text(encoding="utf-8-sig")  # a UTF-8 BOM (spreadsheet export) is fine
        except (OSError, UnicodeDecodeError) as err:
            raise ValueError(f"{file}: cannot read scan path ({err})") from err
        return cls.parse_csv(text, source=str(file), dt=dt)

    @classmethod
    def parse_csv(cls, text: str, source: str = "<csv>", dt: float | None = None) -> "ScanPath":
        header, header_line = {}, {}
        rows, lines_no = [], []
        columns_seen = False
        max_rows = limits.limit("MAX_SCAN_LOCATIONS", limits.MAX_SCAN_LOCATIONS)
        text = text.removeprefix("\ufeff")
        for lineno, line in enumerate(text.splitlines(), start=1):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                for tok in s[1:].split():
                    if "=" in tok:
                        k, v = tok.split("=", 1)
                        header[k.strip()] = v.strip()
                        header_line[k.strip()] = lineno
                continue
            fields = next(csv.reader([s]))
            if not columns_seen:
                names = tuple(f.strip().lower() for f in fields)
                if names != CSV_COLUMNS:
                    raise ValueError(f"{source}:{lineno}: expected the column header {','.join(CSV_COLUMNS)}, got {s!r}")
                columns_seen = True
                continue
            if len(fields) != 6:
                raise ValueError(f"{source}:{lineno}: expected 6 values ({','.join(CSV_COLUMNS)}), got {len(fields)}")
            vals = []
            for name, f in zip(CSV_COLUMNS, fields):
                try:
                    v = float(f)
                except ValueError:
                    raise ValueError(f"{source}:{lineno}: {name} is not a number: {f.strip()!r}") from None
                if not math.isfinite(v):
                    raise ValueError(f"{source}:{lineno}: {name} is {f.strip()} (must be finite)")
                vals.append(v)
            for name, v in zip(CSV_COLUMNS[3:], vals[3:]):
                if not -180.0 <= v <= 180.0:
                    raise ValueError(f"{source}:{lineno}: {name} = {v:g} is outside [-180, 180] (Z-Y-Z Euler angles in degrees)")
            if len(rows) >= max_rows:
                raise ValueError(f"{source}:{lineno}: more than {max_rows:,.0f} locations, the limit "
                                 f"({limits.how_to_raise('MAX_SCAN_LOCATIONS')})")
            rows.append(vals)
            lines_no.append(lineno)
        if not columns_seen:
            raise ValueError(f"{source}: empty scan path (no column header {','.join(CSV_COLUMNS)})")
        if not rows:
            raise ValueError(f"{source}: empty scan path (a header but no locations)")
        if dt is None:
            if "dt_s" not in header:
                raise ValueError(f"{source}: no time step: add a '# dt_s=0.2' header line or pass dt")
            try:
                dt = float(header["dt_s"])
            except ValueError:
                raise ValueError(f"{source}:{header_line['dt_s']}: header dt_s={header['dt_s']!r} "
                                 "is not a number") from None
        standoff = units.m_to_mm(DEFAULT_LAYOUT.probe_standoff)
        if "standoff_mm" in header:
            try:
                standoff = float(header["standoff_mm"])
            except ValueError:
                raise ValueError(f"{source}:{header_line['standoff_mm']}: header standoff_mm="
                                 f"{header['standoff_mm']!r} is not a number (probe stand-off in mm)") from None
        standoff = units.mm_to_m(standoff)
        name = header.get("name", Path(source).stem)
        wp = header.get("workpiece", "")
        try:
            return cls.from_locations(np.array(rows), dt=dt, standoff=standoff,
                                      name="" if name == "-" else name, workpiece="" if wp == "-" else wp)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None


# -- pattern geometry --------------------------------------------------------------------
def _frames_from_view(p_surface, z_view, line_dir, standoff) -> np.ndarray:
    """Probe poses aiming z_P along z_view at surface points, x_P (the laser line)
    as close to line_dir as the view allows."""
    z = z_view / np.linalg.norm(z_view, axis=-1, keepdims=True)
    x = line_dir - np.sum(line_dir * z, axis=-1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1)
    # P sits probe_standoff from the flange; the surface is `standoff` away.
    p = p_surface - (standoff - DEFAULT_LAYOUT.probe_standoff) * z
    return K.make_transform(R, p)


def cylinder_pattern(radius: float, height: float, standoff: float = 0.150, turns: float = 4.0,
                     per_turn: int = 120, margin: float = 0.02, bottom_margin: float = 0.05,
                     dt: float = 0.2) -> ScanPath:
    """A helix around the side of an upright cylinder, probe aimed at the axis, the
    laser line along the axis; ``margin`` keeps clear of the top edge and
    ``bottom_margin`` of the table (the probe body is 60 mm across)."""
    n = max(2, int(round(turns * per_turn)))
    s = np.arange(n) / n
    phi = 2 * np.pi * turns * s
    z = bottom_margin + (height - margin - bottom_margin) * s
    n_out = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=-1)
    pts = radius * n_out + np.stack([np.zeros(n), np.zeros(n), z], axis=-1)
    X = _frames_from_view(pts, -n_out, np.tile([0.0, 0.0, 1.0], (n, 1)), standoff)
    return ScanPath(X, dt=dt, standoff=standoff, name="cylinder")


def sphere_pattern(radius: float, standoff: float = 0.150, turns: float = 4.0, per_turn: int = 100,
                   lat_top_deg: float = 75.0, lat_bottom_deg: float = -5.0, dt: float = 0.2,
                   centre_z: float | None = None) -> ScanPath:
    """A spiral on a sphere with its centre ``centre_z`` above the table top (default
    ``radius``: resting on it), from near the top down to just below the equator,
    probe aimed at the centre, laser line along meridians."""
    n = max(2, int(round(turns * per_turn)))
    s = np.arange(n) / n
    phi = 2 * np.pi * turns * s
    lat = units.deg_to_rad(lat_top_deg + (lat_bottom_deg - lat_top_deg) * s)
    n_out = np.stack([np.cos(lat) * np.cos(phi), np.cos(lat) * np.sin(phi), np.sin(lat)], axis=-1)
    centre = np.array([0.0, 0.0, radius if centre_z is None else centre_z])
    meridian = np.stack([-np.sin(lat) * np.cos(phi), -np.sin(lat) * np.sin(phi), np.cos(lat)], axis=-1)
    X = _frames_from_view(centre + radius * n_out, -n_out, meridian, standoff)
    return ScanPath(X, dt=dt, standoff=standoff, name="sphere")


def planar_pattern(size_x: float, size_y: float, top_z: float, standoff: float = 0.150,
                   line_spacing: float = 0.02, step: float = 0.004, margin: float = 0.01, dt: float = 0.2) -> ScanPath:
    """A zig-zag raster over a horizontal top face at top_z, probe pointing down, the
    laser line across the pass direction."""
    xs = np.arange(-size_x / 2 + margin, size_x / 2 - margin + 1e-9, step)
    ys = np.arange(-size_y / 2 + margin, size_y / 2 - margin + 1e-9, line_spacing)
    pts = []
    for k, y in enumerate(ys):
        row = xs if k % 2 == 0 else xs[::-1]
        pts.append(np.column_stack([row, np.full(len(row), y), np.full(len(row), top_z)]))
    pts = np.concatenate(pts)
    n = len(pts)
    X = _frames_from_view(pts, np.tile([0.0, 0.0, -1.0], (n, 1)), np.tile([0.0, 1.0, 0.0], (n, 1)), standoff)
    return ScanPath(X, dt=dt, standoff=standoff, name="planar")


def mold_pattern(size_x: float, size_y: float, depth: float, wall: float, floor: float,
                 standoff: float = 0.150, tilt_deg: float = 40.0, step: float = 0.005, corner: float = 0.03,
                 dt: float = 0.2) -> ScanPath:
    """Passes inside an open rectangular cavity: one pass along each inner wall at
    mid-depth with the probe tilted from vertical into the wall, keeping ``corner``
    from the corners (nearer, the probe hits the next wall), then a floor pass."""
    ix, iy = size_x / 2 - wall, size_y / 2 - wall  # inner half sizes
    zc = floor + 0.5 * (depth - floor)
    t = units.deg_to_rad(tilt_deg)
    poses = []
    # Walk the walls counter-clockwise: +x wall, +y wall, -x wall, -y wall.
    walls = [((ix, 0.0), (0.0, 1.0), iy), ((0.0, iy), (-1.0, 0.0), ix),
             ((-ix, 0.0), (0.0, -1.0), iy), ((0.0, -iy), (1.0, 0.0), ix)]
    for (cx, cy), (dx, dy), half in walls:
        n_out = np.array([cx, cy]) / np.hypot(cx, cy)  # wall's outward normal (into the wall)
        s = np.arange(-half + corner, half - corner + 1e-9, step)
        pts = np.column_stack([cx + s * dx, cy + s * dy, np.full(len(s), zc)])
        view = np.column_stack([np.full(len(s), n_out[0] * np.sin(t)), np.full(len(s), n_out[1] * np.sin(t)),
                                np.full(len(s), -np.cos(t))])
        poses.append(_frames_from_view(pts, view, np.tile([0.0, 0.0, 1.0], (len(s), 1)), standoff))
    # Floor pass along x through the middle, probe pointing down.
    xs = np.arange(-ix + corner, ix - corner + 1e-9, step)
    pts = np.column_stack([xs[::-1], np.zeros(len(xs)), np.full(len(xs), floor)])
    poses.append(_frames_from_view(pts, np.tile([0.0, 0.0, -1.0], (len(xs), 1)), np.tile([0.0, 1.0, 0.0], (len(xs), 1)), standoff))
    return ScanPath(np.concatenate(poses), dt=dt, standoff=standoff, name="mold")


PATTERNS = ("cylinder", "sphere", "planar", "mold")
# The pattern that suits each workpiece class when none is named.
DEFAULT_PATTERN = {"cylinder": "cylinder", "sphere": "sphere", "mold": "mold", "box": "planar", "stepped": "planar"}


def load_or_make_path(path_file=None, workpiece: str = "cylinder", pattern: str | None = None,
                      standoff: float = 0.150, dt: float | None = None, max_locations: int | None = None) -> ScanPath:
    """A scan path from ``path_file`` (CSV or NPZ), else the predefined ``pattern`` for
    ``workpiece``; only its first ``max_locations`` locations if given."""
    if path_file:
        f = str(path_file)
        path = ScanPath.load_npz(f) if f.endswith(".npz") else ScanPath.load_csv(f, dt=dt)
        path.workpiece = path.workpiece or workpiece
    else:
        path = predefined_path(workpiece, pattern, standoff=standoff, dt=dt or 0.2)
    if max_locations and max_locations < len(path):
        path = ScanPath(path.X_TP[:max_locations], dt=path.dt, standoff=path.standoff, name=path.name,
                        workpiece=path.workpiece)
    return path


def predefined_path(workpiece: str = "cylinder", pattern: str | None = None, standoff: float = 0.150,
                    dt: float = 0.2, **kw) -> ScanPath:
    """The predefined pattern ``pattern`` sized for the named workpiece."""
    wp = C.workpiece(workpiece)
    pattern = pattern or DEFAULT_PATTERN[wp.kind]
    if pattern not in PATTERNS:
        raise ValueError(f"unknown scan pattern {pattern!r}; choose one of {', '.join(PATTERNS)}")
    if pattern == "cylinder":
        if wp.kind == "cylinder":
            r, h = wp.size
        elif wp.kind == "sphere":
            r, h = wp.size[0], 2 * wp.size[0]
        else:
            r, h = 0.5 * max(wp.size[0], wp.size[1]), wp.height
        path = cylinder_pattern(r, h, standoff=standoff, dt=dt, **kw)
    elif pattern == "sphere":
        r = wp.size[0] if wp.kind == "sphere" else 0.5 * max(wp.size[:2]) if wp.kind != "cylinder" else wp.size[0]
        centre_z = wp.sphere_centre_z if wp.kind == "sphere" else None
        path = sphere_pattern(r, standoff=standoff, dt=dt, centre_z=centre_z, **kw)
    elif pattern == "planar":
        if wp.kind == "cylinder":
            sx = sy = np.sqrt(2) * wp.size[0]  # the square inscribed in the top disc
        elif wp.kind == "sphere":
            raise ValueError("the planar pattern needs a flat top face; a sphere has none")
        else:
            sx, sy = wp.size[0], wp.size[1]
        path = planar_pattern(sx, sy, wp.height, standoff=standoff, dt=dt, **kw)
    else:
        if wp.kind != "mold":
            raise ValueError(f"the mold pattern scans a cavity; workpiece {workpiece!r} has none")
        path = mold_pattern(*wp.size, standoff=standoff, dt=dt, **kw)
    path.workpiece = workpiece
    return path
