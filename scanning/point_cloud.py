"""Point clouds of a scan: the cloud, its files (PLY, NPZ), and how good it is.

Pure numpy + scipy + libigl + Embree (no Drake).  Lengths in metres; the workpiece frame T.

- ``PointCloud``: points (n, 3), normals (n, 3), the profile each point came from;
  ``write_ply`` (binary little-endian, ``double x y z``, ``float nx ny nz``,
  ``int profile``) and ``save_npz`` / ``load_npz``, both atomic (written to a
  temporary file and renamed: a reader never sees half a file).
- ``SurfaceMesh``: a triangle mesh of the workpiece as rendered
  (``scancell.models.generate.workpiece_visual_mesh``, the very OBJ the renderer
  draws) with exact point-to-mesh distances (``distances``, libigl's AABB tree),
  first ray hits (``first_hits``, Embree's BVH picks the triangle, the ray
  parameter is then solved in double precision on it) and area-uniform surface
  samples (``sample``);
  ``grid_search_distances`` is the hand-written exact reference it is checked
  against.
- ``ideal_distances``: distance to the ideal shape (analytic cylinder / sphere; the
  boxy workpieces' faces are planar, so their rendered mesh is the ideal shape).
- ``coverage``: the share of surface samples with a cloud point within a radius.
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from scipy.spatial import cKDTree

from scancell.atomic import atomic_path, write_bytes


# -- the cloud -------------------------------------------------------------------------
@dataclass
class PointCloud:
    """Points in the workpiece frame T; ``normals`` unit, facing the probe that saw
    the point; ``profile`` the index of the profile each point came from."""

    points: np.ndarray
    normals: np.ndarray | None = None
    profile: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        p = np.asarray(self.points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"point cloud points must be (n, 3), got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("point cloud points contain NaN or inf")
        self.points = p
        if self.normals is not None:
            nrm = np.asarray(self.normals, dtype=float)
            if nrm.shape != p.shape:
                raise ValueError(f"point cloud normals must match the points' shape {p.shape}, got {nrm.shape}")
            if not np.all(np.isfinite(nrm)):
                raise ValueError("point cloud normals contain NaN or inf")
            self.normals = nrm
        if self.profile is None:
            self.profile = np.full(len(p), -1, dtype=np.int64)
        self.profile = np.asarray(self.profile, dtype=np.int64)
        if self.profile.shape != (len(p),):
            raise ValueError(f"point cloud profile indices must be ({len(p)},), got {self.profile.shape}")

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def merge(cls, clouds, meta: dict | None = None) -> "PointCloud":
        """One cloud from several (normals kept only if every part has them)."""
        clouds = list(clouds)
        if not clouds:
            raise ValueError("nothing to merge: no point clouds given")
        normals = None
        if all(c.normals is not None for c in clouds):
            normals = np.concatenate([c.normals for c in clouds])
        return cls(np.concatenate([c.points for c in clouds]), normals,
                   np.concatenate([c.profile for c in clouds]), dict(meta or {}))

    # -- files ---------------------------------------------------------------------------
    def write_ply(self, file) -> Path:
        """Binary little-endian PLY: double x y z, float nx ny nz (if normals), int profile."""
        file = Path(file)
        n = len(self)
        fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
        if self.normals is not None:
            fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
        fields += [("profile", "<i4")]
        rec = np.empty(n, dtype=fields)
        rec["x"], rec["y"], rec["z"] = self.points.T
        if self.normals is not None:
            rec["nx"], rec["ny"], rec["nz"] = self.normals.T
        rec["profile"] = self.profile
        ply_type = {"<f8": "double", "<f4": "float", "<i4": "int"}
        header = ["ply", "format binary_little_endian 1.0", "comment scancell scan, metres, workpiece (table_top) frame",
                  f"element vertex {n}"]
        header += [f"property {ply_type[t]} {name}" for name, t in fields]
        header += ["end_header"]
        data = ("\n".join(header) + "\n").encode("ascii") + rec.tobytes()
        return write_bytes(file, data)

    def to_arrays(self) -> dict:
        out = {"points": self.points, "profile": self.profile}
        if self.normals is not None:
            out["normals"] = self.normals
        return out

    def save_npz(self, file, **extra) -> Path:
        """NPZ with points, normals, profile and any extra arrays."""
        file = Path(file)
        arrays = {**self.to_arrays(), **{k: np.asarray(v) for k, v in extra.items()}}
        with atomic_path(file) as tmp:
            np.savez(tmp, **arrays)
        return file

    @classmethod
    def load_npz(cls, file) -> "PointCloud":
        file = Path(file)
        try:
            with np.load(file, allow_pickle=False) as d:
                if "points" not in d:
                    raise ValueError(f"{file}: not a point cloud NPZ (no 'points' array)")
                return cls(d["points"], d["normals"] if "normals" in d else None,
                           d["profile"] if "profile" in d else None)
        except (OSError, EOFError) as err:
            raise ValueError(f"{file}: cannot read point cloud NPZ ({err})") from err


# -- triangle geometry -------------------------------------------------------------------
def closest_points_on_triangles(p, a, b, c) -> np.ndarray:
    """Closest point to p on triangle (a, b, c), all (n, 3), vectorized (Ericson,
    Real-Time Collision Detection 5.1.5: Voronoi regions of vertices, edges, face)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v_face, w_face = vb * denom, vc * denom
        v_ab = d1 / (d1 - d3)
        w_ac = d2 / (d2 - d6)
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + ab * v_face[:, None] + ac * w_face[:, None]
    # Later assignments take precedence in the order Ericson tests them, so apply
    # the tests in reverse.
    m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out[m] = b[m] + w_bc[m, None] * (c[m] - b[m])
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out[m] = a[m] + w_ac[m, None] * ac[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out[m] = a[m] + v_ab[m, None] * ab[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


def triangle_grid_samples(T, spacing: float):
    """Points on every triangle of T (m, 3, 3) such that each point of a triangle is
    within ``spacing`` of one of *its* samples: (points (s, 3), triangle index (s,)).

    Per triangle, with a the vertex opposite the shortest edge, p(u, v) = a + u (b - a
    + v (c - b)) on a grid of u and v steps no longer than ``spacing``: long slivers
    (the cylinder's facets) get samples along their length only."""
    T = np.asarray(T, dtype=float)
    e = np.stack([np.linalg.norm(T[:, 1] - T[:, 2], axis=1), np.linalg.norm(T[:, 2] - T[:, 0], axis=1),
                  np.linalg.norm(T[:, 0] - T[:, 1], axis=1)], axis=1)  # edge opposite vertex k
    k = np.argmin(e, axis=1)
    idx = np.arange(len(T))
    a, b, c = T[idx, k], T[idx, (k + 1) % 3], T[idx, (k + 2) % 3]
    n_u = np.maximum(1, np.ceil(np.maximum(e[idx, (k + 1) % 3], e[idx, (k + 2) % 3]) / spacing)).astype(np.int64)
    n_v = np.maximum(1, np.ceil(e[idx, k] / spacing)).astype(np.int64)
    count = (n_u + 1) * (n_v + 1)
    tri = np.repeat(idx, count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    nv1 = (n_v + 1)[tri]
    u = (local // nv1) / n_u[tri]
    v = (local % nv1) / n_v[tri]
    pts = a[tri] + u[:, None] * (b[tri] - a[tri] + v[:, None] * (c[tri] - b[tri]))
    return pts, tri


def grid_search_distances(triangles, points, spacing: float = 0.0005, ks=(32, 128)) -> np.ndarray:
    """Exact unsigned distance of each point to the triangles (m, 3, 3), by a grid of
    samples on the triangles and a KD-tree: the reference that ``SurfaceMesh.distances``
    (libigl's AABB tree) is checked against (a test on a small cloud, and
    bench/scan_eval.py beside it); ~40 s per million points, so not for scans.

    The triangle of the nearest grid sample gives an upper bound u; the closest
    triangle has a sample within u + spacing (triangle_grid_samples), so checking
    the triangles of every sample in that ball is exact.  Passes with k nearest
    samples settle almost every point; a ball query settles the rest."""
    T = np.asarray(triangles, dtype=float)
    grid, owner = triangle_grid_samples(T, spacing)
    tree = cKDTree(grid)

    def exact(p, tri):
        return np.linalg.norm(p - closest_points_on_triangles(p, T[tri, 0], T[tri, 1], T[tri, 2]), axis=1)

    p = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.full(len(p), np.inf)
    todo = np.arange(len(p))
    for k in ks:
        if not len(todo):
            break
        k = min(k, tree.n)
        ds, js = tree.query(p[todo], k=k)
        ds, js = ds.reshape(len(todo), k), js.reshape(len(todo), k)
        dk = exact(np.repeat(p[todo], k, axis=0), owner[js.reshape(-1)]).reshape(len(todo), k).min(axis=1)
        d[todo] = np.minimum(d[todo], dk)
        sure = (ds[:, -1] > d[todo] + spacing) | (k >= tree.n)
        todo = todo[~sure]
    for i in todo:
        tri = np.unique(owner[tree.query_ball_point(p[i], d[i] + spacing)])
        d[i] = exact(np.repeat(p[i : i + 1], len(tri), axis=0), tri).min()
    return d


# Meshes holding a libigl tree: the trees are dropped at exit, before nanobind's
# shutdown check (a mesh kept alive by a Drake system until then would otherwise
# print "leaked instance" warnings).
_MESHES_WITH_TREES: "weakref.WeakSet" = weakref.WeakSet()


@atexit.register
def _drop_trees():
    for mesh in list(_MESHES_WITH_TREES):
        mesh._aabb = None


@numba.njit(cache=True)
def _hit_parameters(tri, normals, triangles, o, d, max_t, t):
    """In place: the ray parameter t of each ray's hit triangle ``tri`` (Embree's
    ids; >= the face count: no hit), solved in double precision on the triangle's
    plane, n.(a - o) / n.d; tri -1 and t inf where no hit or t > max_t."""
    m = triangles.shape[0]
    for i in range(tri.shape[0]):
        f = tri[i]
        if f < 0 or f >= m:  # Embree's invalid id (unsigned -1)
            tri[i], t[i] = -1, np.inf
            continue
        n, a = normals[f], triangles[f, 0]
        num = n[0] * (a[0] - o[i, 0]) + n[1] * (a[1] - o[i, 1]) + n[2] * (a[2] - o[i, 2])
        ti = num / (n[0] * d[i, 0] + n[1] * d[i, 1] + n[2] * d[i, 2])
        if not ti <= max_t:
            tri[i], ti = -1, np.inf
        t[i] = ti


@dataclass(eq=False)
class SurfaceMesh:
    """A triangle mesh (the workpiece frame): exact point distances through libigl's
    AABB tree (double precision), first ray hits through Embree, area-uniform samples.
    ``vertices`` / ``faces``: the indexed mesh (shared vertices, so rays do not slip
    through edges); built from ``triangles`` if not given."""

    triangles: np.ndarray  # (m, 3, 3)
    labels: np.ndarray  # (m,) str, the face kind ('bottom' stands on the table)
    name: str = ""
    vertices: np.ndarray | None = None  # (n, 3)
    faces: np.ndarray | None = None  # (m, 3) int64

    def __post_init__(self):
        self.triangles = np.asarray(self.triangles, dtype=float)
        self.labels = np.asarray(self.labels)
        if self.triangles.ndim != 3 or self.triangles.shape[1:] != (3, 3) or len(self.triangles) == 0:
            raise ValueError(f"a surface mesh needs (m >= 1, 3, 3) triangles, got {self.triangles.shape}")
        if len(self.labels) != len(self.triangles):
            raise ValueError(f"a surface mesh needs one label per triangle ({len(self.triangles)}), "
                             f"got {len(self.labels)}")
        if self.vertices is None or self.faces is None:
            self.vertices = self.triangles.reshape(-1, 3)
            self.faces = np.arange(len(self.vertices)).reshape(-1, 3)
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self._aabb = None
        self._embree = None
        T = self.triangles
        n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        self._normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self._normals.setflags(write=False)

    @classmethod
    def of_workpiece(cls, workpiece: str) -> "SurfaceMesh":
        """The workpiece's rendered surface, in its frame (= table_top, where it is welded)."""
        from scancell.models import cell as C
        from scancell.models.generate import workpiece_visual_mesh

        V, F, labels = workpiece_visual_mesh(C.workpiece(workpiece))
        return cls(V[F], labels, name=workpiece, vertices=V, faces=F)

    def build_tree(self) -> "SurfaceMesh":
        """Builds the AABB tree and the ray scene now (otherwise built on the first query)."""
        self._tree()
        self._rays()
        return self

    def _rays(self):
        if self._embree is None:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            scene = rtcore_scene.EmbreeScene(robust=True)  # watertight: no ray slips through an edge
            TriangleMesh(scene, self.vertices.astype(np.float32), self.faces.astype(np.int32))
            self._embree = scene
        return self._embree

    def _tree(self):
        if self._aabb is None:
            import igl

            self._aabb = igl.AABB()
            self._aabb.init(self.vertices, self.faces)
            _MESHES_WITH_TREES.add(self)
        return self._aabb

    def areas(self) -> np.ndarray:
        T = self.triangles
        return 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)

    def face_normals(self) -> np.ndarray:
        """Unit outward normals (m, 3) (computed once; read-only)."""
        return self._normals

    def closest(self, points):
        """(distance (n,), triangle index (n,), closest point (n, 3)): exact, libigl's
        AABB tree in double precision."""
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if not len(p):
            return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        sq, tri, c = self._tree().squared_distance(self.vertices, self.faces, p)
        return np.sqrt(sq), tri, c

    def distances(self, points) -> np.ndarray:
        """Exact unsigned distance of each point to the mesh (``closest``)."""
        return self.closest(points)[0]

    def first_hits(self, origins, directions, max_t: float = np.inf):
        """First ray hits: (triangle index (k,), -1 for none; ray parameter t (k,),
        inf for none) of rays origin + t direction, t > 0, t <= max_t.

        Embree (single precision) finds the first triangle; t is then solved in
        double precision on that triangle's plane (what libigl's double-precision
        ray test gives: tests/test_scan_probe.py checks the two agree).  ~25x faster
        than libigl's AABB ray test here (~0.2 vs ~4 us per ray on the cylinder), and
        the probe model casts one ray per lit point of every profile."""
        o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).reshape(-1, 3))
        d = np.ascontiguousarray(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
        if not len(o):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        far = np.float32(max_t) if np.isfinite(max_t) else np.float32(np.inf)
        hit = self._rays().run(o.astype(np.float32), d.astype(np.float32), output=1,
                               dists=np.full(len(o), far, dtype=np.float32))
        tri = np.asarray(hit["primID"], dtype=np.int64)
        t = np.empty(len(o))
        _hit_parameters(tri, self._normals, self.triangles, o, d, float(max_t), t)
        return tri, t

    def sample(self, spacing: float, exclude=None, seed: int = 0, mask=None):
        """Area-uniform random surface samples, about one per spacing^2 of area:
        (points (s, 3), normals (s, 3), labels (s,)).  ``exclude``: face labels to
        leave out (default ``UNEXPOSED_LABELS``: the bottom stands on the table, a
        sphere's stem holds it); ``mask`` (m,) bool: faces to use."""
        from scancell.models.generate import UNEXPOSED_LABELS

        keep = ~np.isin(self.labels, list(UNEXPOSED_LABELS if exclude is None else exclude))
        if mask is not None:
            keep &= np.asarray(mask, dtype=bool)
        T, n, lab = self.triangles[keep], self.face_normals()[keep], self.labels[keep]
        a = self.areas()[keep]
        if a.sum() <= 0:
            raise ValueError("no surface left to sample")
        rng = np.random.default_rng(seed)
        count = max(1, int(np.ceil(a.sum() / spacing**2)))
        face = rng.choice(len(T), size=count, p=a / a.sum())
        r1, r2 = rng.random(count), rng.random(count)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        pts = np.einsum("ik,ikj->ij", w, T[face])
        return pts, n[face], lab[face]


# -- the ideal shape ---------------------------------------------------------------------
def ideal_distances(points, workpiece: str) -> np.ndarray | None:
    """Distance to the workpiece's ideal (analytic) surface, or None where the
    rendered mesh is the ideal shape (planar faces: box, mold)."""
    from scancell.models import cell as C

    wp = C.workpiece(workpiece)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if wp.kind == "cylinder":
        r, h = wp.size
        q = np.stack([np.hypot(p[:, 0], p[:, 1]) - r, np.abs(p[:, 2] - h / 2) - h / 2], axis=1)
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        return np.abs(sdf)
    if wp.kind == "sphere":
        # The sphere, and its stem (a cylinder from the table top to the junction):
        # the nearer of the two.
        r, r_stem, stem = wp.size
        d_sphere = np.abs(np.linalg.norm(p - [0.0, 0.0, wp.sphere_centre_z], axis=1) - r)
        q = np.stack([np.hypot(p[:, 0], p[:, 1]) - r_stem, np.abs(p[:, 2] - stem / 2) - stem / 2], axis=1)
        d_stem = np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))
        return np.minimum(d_sphere, d_stem)
    return None


# -- coverage ----------------------------------------------------------------------------
def coverage(points, samples, radius: float) -> tuple[float, np.ndarray]:
    """(share of samples with a cloud point within radius, covered mask (s,))."""
    samples = np.asarray(samples, dtype=float).reshape(-1, 3)
    if len(samples) == 0:
        raise ValueError("coverage needs surface samples, got none")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"coverage radius must be > 0, got {radius!r}")
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return 0.0, np.zeros(len(samples), dtype=bool)
    # A tree over the cloud (unbalanced, uncompacted: ~40 % quicker to build for a
    # one-off query), asked once per surface sample.
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(samples, k=1, distance_upper_bound=radius, workers=-1)
    covered = np.isfinite(d)
    return float(covered.mean()), covered


def distance_stats(d) -> dict:
    """RMS, 99th percentile and max of distances (m)."""
    d = np.asarray(d, dtype=float)
    if len(d) == 0:
        raise ValueError("no distances: the cloud is empty")
    return {"rms": float(np.sqrt(np.mean(d**2))), "p99": float(np.percentile(d, 99)), "max": float(d.max()),
            "mean": float(d.mean()), "n": int(len(d))}
