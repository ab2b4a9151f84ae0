"""Contact detection between convex polyhedra (and walls): broad phase, narrow phase.

Public entry point: :func:`detect` (and its two stages :func:`broad_phase`,
:func:`narrow_phase`). Kernels are private ``_name`` numba functions on plain arrays.

Pipeline
--------
1. World geometry: vertices x = R x_b + p, face normals R n_b and offsets, and an
   axis-aligned box (AABB) per body inflated by ``alert / 2 + 2 slop``.
2. Broad phase: a uniform grid of cell size 1.5 x the mean box extent (at least
   the largest extent / 4); each box is entered in every cell it overlaps and a pair
   is reported only by the cell holding the lower corner of the two boxes'
   intersection, so exactly once (Ericson 2005, Real-Time Collision Detection,
   7.1). Below ``all_pairs_below`` bodies: all pairs, box against box.

   With ``groups`` (bodies that move together, e.g. the tetrahedra of an intact
   fragment, whose mutual contacts the caller does not need), a two-level broad phase
   instead: the grid on the boxes of the groups; then, per overlapping group pair,
   the bodies of each side whose box overlaps the other group's box, box against box,
   and a pair is dropped when it is separated along the line of the two bodies'
   centroids by more than ``alert + c slop`` (the largest distance at which the narrow
   phase can report a point, below). No pair inside a group is ever tested; the
   result is exactly the points of the plain detection between groups. Pairs given
   in ``include_pairs`` are added as they are.
3. Narrow phase, per candidate pair (a, b), a < b, allocation-free scalar code:

   - Separating axis test (Gottschalk, Lin, Manocha 1996; Ericson 2005, 5.2.1) on
     the face normals of both bodies (separation = min over the other body of
     n . x - offset) and on the cross products of the edge pairs that build a face of
     the Minkowski difference (their arcs cross on the Gauss map: Gregorius 2013,
     "The separating axis test between convex polyhedra", GDC). Exit as soon as one
     axis separates by more than ``alert``. The pair's separation is the largest over
     the axes: the exact penetration depth when they overlap, a lower bound of the
     distance when apart (down to ~0.76 of it near vertex-vertex closest features).
     Edge axes are skipped when a face axis is within ``tie`` of the distance of the
     closest vertex pair (they cannot beat it: two tetrahedra sharing a vertex).
   - Face contact (the best face axis is within ``tie`` of the best edge axis): the
     reference face is chosen among the faces whose separation is within ``tie`` of
     the best as the one whose most anti-parallel face on the other body (the incident
     face) is best aligned; ties go to body a, then to the lower face index. Two
     tetrahedra sharing a face therefore always use that face, from body a. The
     incident face is clipped against the side planes of the reference face
     (Sutherland and Hodgman 1974, "Reentrant polygon clipping", CACM 17(1)), each
     clipped vertex keeping the feature it comes from; points with gap <= alert are
     kept, reduced to the 4 extreme ones if more (deepest, farthest from it, largest
     triangle, largest quadrilateral).
   - Edge contact (an edge axis beats every face axis by more than ``tie``): one point
     at the midpoint of the closest points of the two edges (Ericson 2005, 5.1.9).
   - If the clip leaves no point within alert (a vertex approaching a face from
     beside it, bodies touching at a vertex), a single vertex point: the support
     vertex of the incident body and its closest point on the reference face.
   - If the clip keeps points but that support vertex is closer (deeper) than all of
     them by more than ``tie``, it is added as a point too (area 0, kind vertex; the
     deepest of the 4 when reducing). The incident face, chosen by alignment, need not
     hold the incident body's deepest vertex along the reference normal (oblique
     faces, near-tied alignments), and clipping sees only that face: without this
     point two overlapping grains 61 um deep came back with gaps >= +46 um. So, when
     the bodies overlap, the deepest gap of a face contact is the reference face's
     separation. The clipped points alone share the area.

   Every reported gap is >= the true distance of the bodies when they are apart, up to
   the clipping slop: a clipped point lies within slop of every side plane of the
   reference face, hence within slop / sin(theta / 2) of the face (theta its smallest
   angle), and merging moves it by slop at most; so no point is reported for bodies
   farther apart than alert + c slop, c = 1 / sin(theta_min / 2) + 2 over the shape
   table (edge, vertex and wall points are exact). The centroid-line culling of the
   two-level broad phase never drops a pair that would give a point; the box culling of
   step 2 (boxes inflated by 2 slop each side) could only miss a point of a pair
   farther apart than alert + 4 slop (a corner of a face sharper than 30 degrees, within
   its corner excess), the same pairs with or without groups.
   - Prescribed face contacts (``face_contacts``, two tetrahedra sharing a face: the
     bonds of a breakable grain): no separating axis test; one point per vertex of the
     incident face with the same arithmetic as a face clip that keeps every incident
     vertex (gap to the reference plane, midpoint, area shared, key type 0), so the
     same rows as the narrow phase gives for the shared face, and the same keys
     whatever the drift.
4. Walls: every vertex within ``alert`` of a plane is a point.

Conventions
-----------
- Normal n from body a to body b (a < b); gap > 0 separated, < 0 penetration, metres.
- Contact point: the midpoint of the two surface points (incident point and its
  projection on the reference plane; the two closest edge points; vertex and its
  projection on the wall).
- Frame (n, t1, t2) right-handed orthonormal, t1, t2 = the branchless basis of
  Duff et al. (2017), "Building an orthonormal basis, revisited", JCGT 6(1):
  a deterministic function of n alone, continuous except across n_z = 0 sign flips.
- Area: face contacts (incident face within ``face_angle`` of anti-parallel to the
  reference face) carry area = clipped polygon area / number of points kept. Vertex,
  edge and oblique-face contacts carry area 0. Wall contacts: area 0, except that the
  vertices of a face lying flat on the wall (within ``face_angle``) share that face's
  area equally.
- Walls are bodies: plane k has body index ``n_bodies + k`` and is always body_b.
  Normal (from the grain to the wall) = minus the wall's normal (which points into
  the sample side); gap = signed distance of the vertex to the plane.
- Tolerances are relative to the pair's length scale L = max(radius_a, radius_b)
  (bounding radii): ``slop = rel_slop * L`` (an incident vertex up to slop outside a
  side of the reference face counts as inside and is kept as it is, crossings are cut
  on the true side plane, clipped points closer than slop are merged) and
  ``tie = rel_tie * L``. Nothing is absolute, so the same scene in millimetres or in
  kilometres gives the same contacts (LMGC90's absolute 1e-8 missed the face contacts
  of 4 cm grains in SI units). The only absolute numbers are dimensionless (cosines,
  relative parallelism thresholds).
- Order: body-body contacts by increasing (a, b), then wall contacts by increasing
  (a, plane), points of a pair in polygon order. Deterministic.

Persistent keys
---------------
Each point gets an int64 key that stays the same while the same pair of features
touches (the idea of Box2D's b2ContactFeature, Catto 2006-2010)::

    key = a << 43 | b << 23 | side << 22 | type << 20 | i1 << 10 | i2

with a, b < 2**20 the bodies (walls: n_bodies + k), side = 1 if the reference face
is on body b, and (type, i1, i2) the origin of the point, as local feature indices
of the bodies (each < 1024):

    type 0  an incident vertex (i1) inside the reference face (i2)
            (also vertex fall-back and support-vertex points, and wall points:
            i1 the vertex, i2 = 0)
    type 1  a reference vertex (i1) inside the incident face (i2)
    type 2  an incident edge (i2) crossing a side of the reference face, its edge (i1)
    type 3  edge-edge contact: edge i1 of a, edge i2 of b

Keys are unique within one call. :func:`decode_key` unpacks them.
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numba
import numpy as np

from lcpgrain import _fixed
from lcpgrain.dynamics._numba import NJIT, NJIT_PARALLEL, njit, prange
from lcpgrain.dynamics.shapes import ShapeTable
from lcpgrain.geometry import GeometryError

__all__ = ["Contacts", "Planes", "DetectionOptions", "detect", "broad_phase", "narrow_phase",
           "decode_key", "contact_frames", "KIND_FACE", "KIND_VERTEX", "KIND_EDGE", "KIND_PLANE",
           "MAX_BODIES"]

KIND_FACE = 0
"""Face-face point (parallel faces): carries area."""
KIND_VERTEX = 1
"""Point from an oblique face clip or a vertex fall-back: area 0."""
KIND_EDGE = 2
"""Edge-edge point: area 0."""
KIND_PLANE = 3
"""Wall (plane) point."""

MAX_BODIES = 1 << 20
"""n_bodies + n_planes must stay below this (20 bits per body in the keys)."""

PARALLEL_MIN_PAIRS = 4096
"""Below this many candidate pairs the narrow phase runs on one thread."""

PARALLEL_MIN_GROUP_PAIRS = 512
"""Below this many overlapping group pairs the two-level broad phase runs on one thread."""

PARALLEL_CHUNKS = 16
"""Chunks per thread of the parallel kernels, handed out one at a time (dynamic scheduling, so a
thread that loses its core to another process does not hold the others up). Each chunk writes
its own rows, gathered in chunk order: the output does not depend on the threads."""


class _dynamic_chunks:
    """Context: the prange loops launched inside hand out their iterations one at a time."""

    def __enter__(self):
        self._old = numba.set_parallel_chunksize(1)

    def __exit__(self, *exc):
        numba.set_parallel_chunksize(self._old)
        return False


# ---------------------------------------------------------------------- records
@dataclass(frozen=True, eq=False)
class Planes:
    """Walls: infinite planes, each a body indexed after the grains.

    Attributes
    ----------
    points : (k, 3) float64, m
        A point of each plane.
    normals : (k, 3) float64
        Unit normal of each plane, pointing into the sample side (where the grains are).
    """

    points: np.ndarray
    normals: np.ndarray

    @classmethod
    def make(cls, points, normals) -> "Planes":
        """Validated planes; normals are normalised.

        Raises
        ------
        GeometryError
            Shapes other than (k, 3), non-finite values or a zero normal.
        """
        p = np.array(points, dtype=np.float64).reshape(-1, 3) if np.size(points) else np.zeros((0, 3))
        n = np.array(normals, dtype=np.float64).reshape(-1, 3) if np.size(normals) else np.zeros((0, 3))
        if p.shape != n.shape:
            raise GeometryError(f"plane points {p.shape} and normals {n.shape} must have the same shape (k, 3)")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise GeometryError("plane points and normals must be finite")
        nn = np.linalg.norm(n, axis=1)
        if np.any(nn == 0):
            raise GeometryError(f"plane {int(np.argmin(nn))} has a zero normal")
        n = n / nn[:, None]
        p.setflags(write=False)
        n.setflags(write=False)
        return cls(p, n)

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class DetectionOptions:
    """Tolerances and switches of :func:`detect`; lengths relative to each pair's size L.

    Attributes
    ----------
    rel_slop : float
        Reference faces are enlarged by ``rel_slop * L`` for clipping, and clipped
        points closer than that are merged. Default 1e-5 (so a face shared by two
        tetrahedra keeps exactly its 3 points, and keys, under motions below it).
    rel_tie : float
        Separations within ``rel_tie * L`` are ties: faces win over edges, and among
        tied reference faces the best-aligned one wins. Default 1e-4.
    face_angle : float
        Faces within this angle (rad) of anti-parallel make a face contact (with
        area); beyond it the clipped points carry area 0. Default 0.01 rad.
    broad : {"auto", "grid", "all"}
        Broad phase: uniform grid, all pairs, or all pairs below ``all_pairs_below``
        bodies and the grid above.
    all_pairs_below : int
        Default 32.
    parallel : bool
        Run the narrow phase on all numba threads (results are identical). Default True.
    """

    rel_slop: float = 1e-5
    rel_tie: float = 1e-4
    face_angle: float = 0.01
    broad: str = "auto"
    all_pairs_below: int = 32
    parallel: bool = True

    def __post_init__(self):
        for name in ("rel_slop", "rel_tie", "face_angle"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise GeometryError(f"DetectionOptions.{name} must be finite and >= 0, got {v!r}")
        if self.rel_slop > 1e-2 or self.rel_tie > 1e-2:
            raise GeometryError(f"relative tolerances must be small (<= 1e-2), got rel_slop={self.rel_slop!r}, "
                                f"rel_tie={self.rel_tie!r}")
        if self.broad not in ("auto", "grid", "all"):
            raise GeometryError(f"DetectionOptions.broad must be 'auto', 'grid' or 'all', got {self.broad!r}")


@dataclass(frozen=True, eq=False)
class Contacts:
    """Contact points (struct of arrays, m points).

    Attributes
    ----------
    body_a, body_b : (m,) int64
        The two bodies, body_a < body_b; walls are bodies ``n_bodies + k``.
    point : (m, 3) float64, m
        Contact point, world frame (midpoint of the two surface points).
    normal : (m, 3) float64
        Unit normal, from body_a to body_b.
    t1, t2 : (m, 3) float64
        Tangents: (normal, t1, t2) is a right-handed orthonormal frame.
    gap : (m,) float64, m
        Signed distance along the normal, negative when penetrating.
    area : (m,) float64, m^2
        Area carried by the point (face contacts: clipped area / points), else 0.
    key : (m,) int64
        Persistent identity of the point (see the module notes, :func:`decode_key`).
    kind : (m,) int8
        KIND_FACE, KIND_VERTEX, KIND_EDGE or KIND_PLANE.
    n_bodies : int
        Number of (non-wall) bodies of the call.
    stats : dict
        Pairs through the separating axis test (``pairs``), prescribed face contacts
        (``face_contacts``) and stage timings of the call (not part of the result proper).

    Notes
    -----
    The arrays may be views of larger output buffers (no copy is made after the narrow
    phase); copy them if many steps are kept.
    """

    body_a: np.ndarray
    body_b: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    gap: np.ndarray
    area: np.ndarray
    key: np.ndarray
    kind: np.ndarray
    n_bodies: int = 0
    stats: dict = field(default_factory=dict, compare=False, repr=False)

    def __len__(self) -> int:
        return int(self.gap.shape[0])

    def frames(self) -> np.ndarray:
        """(m, 3, 3) local frames, rows (n, t1, t2): u_local = frames @ u_world."""
        return np.stack([self.normal, self.t1, self.t2], axis=1)

    def select(self, mask) -> "Contacts":
        """The contacts where ``mask`` (m,) bool, or at integer indices."""
        f = {k: getattr(self, k)[mask] for k in ("body_a", "body_b", "point", "normal", "t1", "t2", "gap",
                                                  "area", "key", "kind")}
        return Contacts(**f, n_bodies=self.n_bodies, stats=dict(self.stats))


def decode_key(key) -> tuple[np.ndarray, ...]:
    """Unpack contact keys into (body_a, body_b, side, type, i1, i2), int64 arrays."""
    k = np.asarray(key, dtype=np.int64)
    return ((k >> 43) & 0xFFFFF, (k >> 23) & 0xFFFFF, (k >> 22) & 1, (k >> 20) & 3, (k >> 10) & 0x3FF,
            k & 0x3FF)


# ---------------------------------------------------------------------- kernels: world geometry
@njit(**NJIT)
def _world(vertices, vertex_start, face_normals, face_offsets, face_start, pos, rot, margin,
           vw, nw, dw, lo, hi):
    """World vertices, normals, offsets, inflated AABBs; returns the max |R^T R - 1| entry."""
    n = pos.shape[0]
    err = 0.0
    for b in range(n):
        r00, r01, r02 = rot[b, 0, 0], rot[b, 0, 1], rot[b, 0, 2]
        r10, r11, r12 = rot[b, 1, 0], rot[b, 1, 1], rot[b, 1, 2]
        r20, r21, r22 = rot[b, 2, 0], rot[b, 2, 1], rot[b, 2, 2]
        for i in range(3):
            for j in range(3):
                s = rot[b, 0, i] * rot[b, 0, j] + rot[b, 1, i] * rot[b, 1, j] + rot[b, 2, i] * rot[b, 2, j]
                if i == j:
                    s -= 1.0
                if abs(s) > err:
                    err = abs(s)
        px, py, pz = pos[b, 0], pos[b, 1], pos[b, 2]
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        for v in range(vertex_start[b], vertex_start[b + 1]):
            x, y, z = vertices[v, 0], vertices[v, 1], vertices[v, 2]
            wx = r00 * x + r01 * y + r02 * z + px
            wy = r10 * x + r11 * y + r12 * z + py
            wz = r20 * x + r21 * y + r22 * z + pz
            vw[v, 0] = wx
            vw[v, 1] = wy
            vw[v, 2] = wz
            l0 = min(l0, wx)
            l1 = min(l1, wy)
            l2 = min(l2, wz)
            h0 = max(h0, wx)
            h1 = max(h1, wy)
            h2 = max(h2, wz)
        lo[b, 0] = l0 - margin
        lo[b, 1] = l1 - margin
        lo[b, 2] = l2 - margin
        hi[b, 0] = h0 + margin
        hi[b, 1] = h1 + margin
        hi[b, 2] = h2 + margin
        for f in range(face_start[b], face_start[b + 1]):
            x, y, z = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
            wx = r00 * x + r01 * y + r02 * z
            wy = r10 * x + r11 * y + r12 * z
            wz = r20 * x + r21 * y + r22 * z
            nw[f, 0] = wx
            nw[f, 1] = wy
            nw[f, 2] = wz
            dw[f] = face_offsets[f] + wx * px + wy * py + wz * pz
    return err


# ---------------------------------------------------------------------- kernels: broad phase
@njit(**NJIT)
def _overlap(lo, hi, i, j):
    return (lo[i, 0] <= hi[j, 0] and lo[j, 0] <= hi[i, 0] and lo[i, 1] <= hi[j, 1] and lo[j, 1] <= hi[i, 1]
            and lo[i, 2] <= hi[j, 2] and lo[j, 2] <= hi[i, 2])


@njit(**NJIT)
def _push(buf, m, i, j):
    if m >= buf.shape[0]:
        nb = np.empty((2 * buf.shape[0] + 16, 2), dtype=np.int64)
        for k in range(m):  # explicit loops: slice assignment is slow to compile
            nb[k, 0] = buf[k, 0]
            nb[k, 1] = buf[k, 1]
        buf = nb
    if i < j:
        buf[m, 0] = i
        buf[m, 1] = j
    else:
        buf[m, 0] = j
        buf[m, 1] = i
    return buf, m + 1


@njit(**NJIT)
def _all_pairs(lo, hi):
    """Pairs (i < j) of overlapping boxes by testing all n (n - 1) / 2 pairs, sorted."""
    n = lo.shape[0]
    buf = np.empty((max(16, 4 * n), 2), dtype=np.int64)
    m = 0
    for i in range(n):
        for j in range(i + 1, n):
            if _overlap(lo, hi, i, j):
                buf, m = _push(buf, m, i, j)
    out = np.empty((m, 2), dtype=np.int64)
    for k in range(m):
        out[k, 0] = buf[k, 0]
        out[k, 1] = buf[k, 1]
    return out


@njit(**NJIT)
def _order_pairs(buf, m, n):
    """Pairs sorted by (i, j): counting sort on i, insertion sort of each i's j's. O(m + n)."""
    cnt = np.zeros(n + 1, dtype=np.int64)
    for k in range(m):
        cnt[buf[k, 0] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    out = np.empty((m, 2), dtype=np.int64)
    pos = np.empty(n, dtype=np.int64)
    for i in range(n):
        pos[i] = cnt[i]
    for k in range(m):
        i = buf[k, 0]
        out[pos[i], 0] = i
        out[pos[i], 1] = buf[k, 1]
        pos[i] += 1
    for i in range(n):
        for k in range(cnt[i] + 1, cnt[i + 1]):
            v = out[k, 1]
            t = k - 1
            while t >= cnt[i] and out[t, 1] > v:
                out[t + 1, 1] = out[t, 1]
                t -= 1
            out[t + 1, 1] = v
    return out


@njit(**NJIT)
def _grid_scan(cstart, cend, nocc, e_b, e_key, e_box, e_m, buf):
    """Box tests within each occupied bucket; writes up to len(buf) pairs, returns the count.

    A pair (u, v) is reported by its cell when both entries are in the same cell
    (e_key, buckets may hold several cells), the cell owns the pair (e_m[u] has bit k
    set when u's lower-corner cell equals the cell on axis k: owner iff
    (e_m[u] | e_m[v]) == 7) and the boxes overlap.
    """
    cap = buf.shape[0]
    m = 0
    for q in range(nocc):
        s0, s1 = cstart[q], cend[q]
        for u in range(s0, s1):
            la0, la1, la2 = e_box[u, 0], e_box[u, 1], e_box[u, 2]
            ha0, ha1, ha2 = e_box[u, 3], e_box[u, 4], e_box[u, 5]
            mu = e_m[u]
            ku = e_key[u]
            for v in range(u + 1, s1):
                if ((mu | e_m[v]) == 7 and la0 <= e_box[v, 3] and e_box[v, 0] <= ha0 and la1 <= e_box[v, 4]
                        and e_box[v, 1] <= ha1 and la2 <= e_box[v, 5] and e_box[v, 2] <= ha2
                        and e_key[v] == ku):
                    if m < cap:
                        buf[m, 0] = e_b[u]  # e_b[u] < e_b[v]: bodies ascend within a bucket
                        buf[m, 1] = e_b[v]
                    m += 1
    return m


@njit(**NJIT)
def _grid_pairs(lo, hi):
    """Pairs (i < j) of overlapping boxes, sorted, by a uniform grid (multi-cell insertion).

    Cell size: 1.5 x the mean box extent (at least the largest / 4; measured best on
    the oedometer benchmark). Each box is entered in every cell it overlaps; a pair
    is reported only by the cell holding the lower corner of the boxes' intersection
    (componentwise max of their lower-corner cells), so exactly once (Ericson 2005,
    7.1.3-7.1.5). Entries are grouped by counting sort on the cell index, or on the
    cell index modulo 2 x entries + 1 when the grid is much larger than the entries
    (a spatial hash, Teschner et al. 2003; cells sharing a bucket are told apart).
    """
    n = lo.shape[0]
    g0 = np.empty(3)
    g1 = np.empty(3)
    for k in range(3):
        g0[k] = np.inf
        g1[k] = -np.inf
    esum = 0.0
    emax = 0.0
    for i in range(n):
        e = 0.0
        for k in range(3):
            e = max(e, hi[i, k] - lo[i, k])
            g0[k] = min(g0[k], lo[i, k])
            g1[k] = max(g1[k], hi[i, k])
        esum += e
        emax = max(emax, e)
    cs = max(1.5 * esum / n, 0.25 * emax)
    span = max(g1[0] - g0[0], max(g1[1] - g0[1], g1[2] - g0[2]))
    cs = max(cs, span / 1048576.0)
    if not cs > 0.0:
        cs = 1.0
    d0 = int((g1[0] - g0[0]) / cs) + 1
    d1 = int((g1[1] - g0[1]) / cs) + 1
    d2 = int((g1[2] - g0[2]) / cs) + 1
    c0 = np.empty((n, 3), dtype=np.int64)
    c1 = np.empty((n, 3), dtype=np.int64)
    dims = (d0, d1, d2)
    total = 0
    for i in range(n):
        cnt = 1
        for k in range(3):
            c0[i, k] = int((lo[i, k] - g0[k]) / cs)
            c1[i, k] = min(int((hi[i, k] - g0[k]) / cs), dims[k] - 1)
            cnt *= c1[i, k] - c0[i, k] + 1
        total += cnt
    ncell = d0 * d1 * d2
    nb = ncell if ncell <= 4 * total + 1024 else 2 * total + 1
    ekey = np.empty(total, dtype=np.int64)
    ebody = np.empty(total, dtype=np.int64)
    emask = np.empty(total, dtype=np.int64)
    start = np.zeros(nb + 1, dtype=np.int64)
    t = 0
    for i in range(n):
        for x in range(c0[i, 0], c1[i, 0] + 1):
            for y in range(c0[i, 1], c1[i, 1] + 1):
                for z in range(c0[i, 2], c1[i, 2] + 1):
                    key = (x * d1 + y) * d2 + z
                    ekey[t] = key
                    ebody[t] = i
                    emask[t] = (c0[i, 0] == x) | ((c0[i, 1] == y) << 1) | ((c0[i, 2] == z) << 2)
                    start[key % nb + 1] += 1
                    t += 1
    for c in range(nb):
        start[c + 1] += start[c]
    # keep only the buckets with >= 2 entries, contiguous, bodies ascending (stable)
    pos = np.empty(nb, dtype=np.int64)
    nocc = 0
    ne = 0
    for c in range(nb):
        k = start[c + 1] - start[c]
        if k >= 2:
            pos[c] = ne
            ne += k
            nocc += 1
        else:
            pos[c] = -1
    cstart = np.empty(nocc, dtype=np.int64)
    cend = np.empty(nocc, dtype=np.int64)
    q = 0
    for c in range(nb):
        if pos[c] >= 0:
            cstart[q] = pos[c]
            cend[q] = pos[c] + start[c + 1] - start[c]
            q += 1
    e_b = np.empty(ne, dtype=np.int64)
    e_key = np.empty(ne, dtype=np.int64)
    e_m = np.empty(ne, dtype=np.int64)
    e_box = np.empty((ne, 6))
    for t in range(total):
        c = ekey[t] % nb
        u = pos[c]
        if u < 0:
            continue
        pos[c] = u + 1
        i = ebody[t]
        e_b[u] = i
        e_key[u] = ekey[t]
        e_m[u] = emask[t]
        for k in range(3):
            e_box[u, k] = lo[i, k]
            e_box[u, 3 + k] = hi[i, k]
    buf = np.empty((max(16, 12 * n), 2), dtype=np.int64)
    m = _grid_scan(cstart, cend, nocc, e_b, e_key, e_box, e_m, buf)
    if m > buf.shape[0]:
        buf = np.empty((m, 2), dtype=np.int64)
        m = _grid_scan(cstart, cend, nocc, e_b, e_key, e_box, e_m, buf)
    return _order_pairs(buf, m, n)


@njit(**NJIT)
def _group_setup(lo, hi, groups, n_groups, use_grid):
    """Level 1 of the two-level broad phase (:func:`_group_chunk`).

    Returns the group boxes (union of the members' boxes), the overlapping group pairs
    (uniform grid, :func:`_grid_pairs`, or all pairs when ``use_grid`` is False), and
    per group pair q = (F, G) the members of F whose box overlaps G's box, then those
    of G whose box overlaps F's (``lst[loff[q]:loff[q + 1]]``, bodies ascending; none of
    G's when none of F's), their counts ``nf_[q]``, ``ng_[q]`` and the first output row
    of the pair (``off``, prefix sum of nf_ ng_). The lists are made once here, for
    the offsets, and read by level 2.
    """
    n = lo.shape[0]
    cnt = np.zeros(n_groups + 1, dtype=np.int64)
    for i in range(n):
        cnt[groups[i] + 1] += 1
    for g in range(n_groups):
        cnt[g + 1] += cnt[g]
    members = np.empty(n, dtype=np.int64)
    fill = cnt[:-1].copy()
    for i in range(n):  # ascending bodies within each group
        g = groups[i]
        members[fill[g]] = i
        fill[g] += 1
    glo = np.empty((n_groups, 3))
    ghi = np.empty((n_groups, 3))
    for g in range(n_groups):
        for k in range(3):
            glo[g, k] = np.inf
            ghi[g, k] = -np.inf
        for t in range(cnt[g], cnt[g + 1]):
            i = members[t]
            for k in range(3):
                glo[g, k] = min(glo[g, k], lo[i, k])
                ghi[g, k] = max(ghi[g, k], hi[i, k])
    if use_grid:
        gp = _grid_pairs(glo, ghi)
    else:
        gp = _all_pairs(glo, ghi)
    nq = gp.shape[0]
    cap = 0
    for q in range(nq):
        cap += cnt[gp[q, 0] + 1] - cnt[gp[q, 0]] + cnt[gp[q, 1] + 1] - cnt[gp[q, 1]]
    lst = np.empty(cap, dtype=np.int64)
    loff = np.zeros(nq + 1, dtype=np.int64)
    nf_ = np.zeros(nq, dtype=np.int64)
    ng_ = np.zeros(nq, dtype=np.int64)
    off = np.zeros(nq + 1, dtype=np.int64)
    for q in range(nq):
        f = gp[q, 0]
        g = gp[q, 1]
        t = loff[q]
        nf_[q] = _list_in(lo, hi, members, cnt[f], cnt[f + 1], glo, ghi, g, lst, t)
        if nf_[q]:
            ng_[q] = _list_in(lo, hi, members, cnt[g], cnt[g + 1], glo, ghi, f, lst, t + nf_[q])
        loff[q + 1] = t + nf_[q] + ng_[q]
        off[q + 1] = off[q] + nf_[q] * ng_[q]
    return glo, ghi, gp, lst, loff, nf_, ng_, off


@njit(**NJIT)
def _group_chunk(q0, q1, lst, loff, nf_, ng_, off, lo, hi, pos, vw, vertex_start, radius, thr0, fac, buf):
    """Level 2 of the two-level broad phase for group pairs q0:q1, rows from off[q0]; returns the row after the last.

    Per group pair (F, G): the members of F whose box overlaps G's box against the
    members of G whose box overlaps F's (listed by :func:`_group_setup`); a pair (i, j)
    is kept when their boxes overlap and they are not separated along the line of
    their centroids d (unit) by more than ``thr0 + fac * max(radius_i, radius_j)``:
    min_j d.x - max_i d.x is a lower bound of their distance, and that threshold is
    above the largest distance at which the narrow phase can report a point (module
    notes), so no point is lost.
    """
    m = off[q0]
    for q in range(q0, q1):
        nf = nf_[q]
        ng = ng_[q]
        lf = loff[q]
        lg = lf + nf
        for u in range(nf):
            i = lst[lf + u]
            for v in range(ng):
                j = lst[lg + v]
                if not ((lo[i, 0] <= hi[j, 0]) & (lo[j, 0] <= hi[i, 0]) & (lo[i, 1] <= hi[j, 1])
                        & (lo[j, 1] <= hi[i, 1]) & (lo[i, 2] <= hi[j, 2]) & (lo[j, 2] <= hi[i, 2])):
                    continue
                dx = pos[j, 0] - pos[i, 0]
                dy = pos[j, 1] - pos[i, 1]
                dz = pos[j, 2] - pos[i, 2]
                dd = dx * dx + dy * dy + dz * dz
                cut = False
                if dd > 0.0:  # along d unnormalised: cut when (bot - top) / |d| > threshold
                    top = -np.inf
                    for t in range(vertex_start[i], vertex_start[i + 1]):
                        top = max(top, dx * vw[t, 0] + dy * vw[t, 1] + dz * vw[t, 2])
                    bot = np.inf
                    for t in range(vertex_start[j], vertex_start[j + 1]):
                        bot = min(bot, dx * vw[t, 0] + dy * vw[t, 1] + dz * vw[t, 2])
                    thr = thr0 + fac * max(radius[i], radius[j])
                    sep = bot - top
                    cut = (sep > 0.0) & (sep * sep > thr * thr * dd)
                # branch-free (about half the pairs are cut): the row is written, and kept
                # (m advanced) unless cut; m stays below off[q1], the rows of these group pairs
                buf[m, 0] = min(i, j)
                buf[m, 1] = max(i, j)
                m += 1 - cut
    return m


@njit(**NJIT_PARALLEL)
def _group_parallel(bounds, lst, loff, nf_, ng_, off, lo, hi, pos, vw, vertex_start, radius, thr0, fac, buf, ends):
    """Chunk c handles group pairs bounds[c]:bounds[c + 1]; ends[c] = its last row."""
    for c in prange(bounds.shape[0] - 1):
        ends[c] = _group_chunk(bounds[c], bounds[c + 1], lst, loff, nf_, ng_, off, lo, hi, pos, vw, vertex_start,
                               radius, thr0, fac, buf)


@njit(**NJIT)
def _group_finish(buf, starts, ends, n):
    """The rows starts[c]:ends[c] of every chunk, together, sorted by (i, j)."""
    m = 0
    for c in range(starts.shape[0]):
        for r in range(starts[c], ends[c]):
            buf[m, 0] = buf[r, 0]
            buf[m, 1] = buf[r, 1]
            m += 1
    return _order_pairs(buf, m, n)


@njit(**NJIT)
def _list_in(lo, hi, members, t0, t1, glo, ghi, g, out, o0):
    """Members of members[t0:t1] whose box overlaps group g's box, into out[o0:]; returns their count.

    Branch-free (about half the members pass, a branch would be mispredicted): every
    member is written at the next free slot, which advances only when it passes, so
    out[o0:o0 + t1 - t0] may be overwritten.
    """
    c = 0
    for t in range(t0, t1):
        i = members[t]
        out[o0 + c] = i
        c += ((lo[i, 0] <= ghi[g, 0]) & (glo[g, 0] <= hi[i, 0]) & (lo[i, 1] <= ghi[g, 1]) & (glo[g, 1] <= hi[i, 1])
              & (lo[i, 2] <= ghi[g, 2]) & (glo[g, 2] <= hi[i, 2]))
    return c


@njit(**NJIT)
def _merge_pairs(p1, p2, f2):
    """Union of two sorted pair lists (rows (i, j) ascending), sorted; p2's rows carry faces f2 (-1: none).

    Returns (pairs (m, 2), pface (m, 2)): a pair in both lists appears once, with p2's faces.
    """
    n1 = p1.shape[0]
    n2 = p2.shape[0]
    out = np.empty((n1 + n2, 2), dtype=np.int64)
    pf = np.empty((n1 + n2, 2), dtype=np.int64)
    i = 0
    j = 0
    m = 0
    while i < n1 or j < n2:
        if j >= n2:
            take = 1
        elif i >= n1:
            take = 2
        elif p1[i, 0] < p2[j, 0] or (p1[i, 0] == p2[j, 0] and p1[i, 1] < p2[j, 1]):
            take = 1
        elif p1[i, 0] == p2[j, 0] and p1[i, 1] == p2[j, 1]:
            take = 3
        else:
            take = 2
        if take == 1:
            out[m, 0] = p1[i, 0]
            out[m, 1] = p1[i, 1]
            pf[m, 0] = -1
            pf[m, 1] = -1
            i += 1
        else:
            out[m, 0] = p2[j, 0]
            out[m, 1] = p2[j, 1]
            pf[m, 0] = f2[j, 0]
            pf[m, 1] = f2[j, 1]
            j += 1
            if take == 3:
                i += 1
        m += 1
    return out[:m], pf[:m]


# ---------------------------------------------------------------------- kernels: narrow phase
@njit(**NJIT)
def _pack(a, b, side, typ, i1, i2):
    return (a << 43) | (b << 23) | (side << 22) | (typ << 20) | (i1 << 10) | i2


@njit(**NJIT)
def _segments_closest(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z):
    """Closest points of segments p0p1, q0q1 (Ericson 2005, 5.1.9): returns (s, t)."""
    d1x, d1y, d1z = p1x - p0x, p1y - p0y, p1z - p0z
    d2x, d2y, d2z = q1x - q0x, q1y - q0y, q1z - q0z
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    den = a * e - b * b
    s = 0.0
    if den > 1e-30 * a * e:
        s = min(max((b * f - c * e) / den, 0.0), 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, t


@njit(**NJIT)
def _face_rows(a, b, ref, inc, m, vw, nw, dw, vertex_start, face_start, face_loop_start, face_vertices, alert,
               cos_face, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind):
    """Points of a prescribed face contact (reference face ``ref``, incident face ``inc``), from row m.

    The rows the narrow phase writes for that pair when it picks these two faces and
    the incident face lies inside the reference face's side planes (no vertex clipped,
    none merged): one point per incident vertex with gap <= alert, in loop order, each
    the same arithmetic as in :func:`_narrow_chunk` (gap to the reference plane, the
    midpoint, the clipped area shared by the points kept, key type 0). Returns the row
    after the last.

    One exit, no early return: numba increfs the 14 array arguments on entry and
    decrefs them on exit (atomic operations), and its reference-count pruning removes
    those pairs only when the function has a single return. With an early return they
    stayed, about 30 atomic operations per call: two thirds of this function's time.
    """
    if face_start[a] <= ref < face_start[a + 1]:
        rb, ib, side, sgn = a, b, 0, 1.0
    else:
        rb, ib, side, sgn = b, a, 1, -1.0
    nfx, nfy, nfz = nw[ref, 0], nw[ref, 1], nw[ref, 2]
    dref = dw[ref]
    il0, il1 = face_loop_start[inc], face_loop_start[inc + 1]
    npoly = il1 - il0
    v0 = face_vertices[il0]
    area = 0.0
    for i in range(1, npoly - 1):
        vi = face_vertices[il0 + i]
        vj = face_vertices[il0 + i + 1]
        ux = vw[vi, 0] - vw[v0, 0]
        uy = vw[vi, 1] - vw[v0, 1]
        uz = vw[vi, 2] - vw[v0, 2]
        wx = vw[vj, 0] - vw[v0, 0]
        wy = vw[vj, 1] - vw[v0, 1]
        wz = vw[vj, 2] - vw[v0, 2]
        area += nfx * (uy * wz - uz * wy) + nfy * (uz * wx - ux * wz) + nfz * (ux * wy - uy * wx)
    area = 0.5 * abs(area)
    face = -(nfx * nw[inc, 0] + nfy * nw[inc, 1] + nfz * nw[inc, 2]) >= cos_face
    nkeep = 0
    for t in range(il0, il1):
        v = face_vertices[t]
        if nfx * vw[v, 0] + nfy * vw[v, 1] + nfz * vw[v, 2] - dref <= alert:
            nkeep += 1
    per = area / nkeep if face and nkeep > 0 else 0.0
    iv0 = vertex_start[ib]
    rloc = ref - face_start[rb]
    for t in range(il0, il1):
        v = face_vertices[t]
        x, y, z = vw[v, 0], vw[v, 1], vw[v, 2]
        g = nfx * x + nfy * y + nfz * z - dref
        if g > alert:
            continue
        _row(m, a, b, x - 0.5 * g * nfx, y - 0.5 * g * nfy, z - 0.5 * g * nfz, sgn * nfx, sgn * nfy, sgn * nfz, g, per,
             _pack(a, b, side, 0, v - iv0, rloc), 0 if face else 1, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area,
             o_key, o_kind)
        m += 1
    return m


@njit(**NJIT)
def _narrow_chunk(pairs, pface, p0, p1, row0, pos, vw, nw, dw, vertex_start, face_start, face_loop_start,
                  face_vertices, face_edges, edge_start, edges, edge_faces, radius, alert, rel_slop, rel_tie, cos_face,
                  max_faces, max_fv, max_edges, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind):
    """Contact points of pairs p0:p1 (a < b), written from row row0; returns the row after the last.

    Allocation-free per pair: all scratch (separations, clipping buffers) is allocated
    once here. Each pair writes at most 4 rows. A pair with ``pface[k, 0] >= 0`` is a
    prescribed face contact (reference face pface[k, 0], incident face pface[k, 1]):
    its rows come from :func:`_face_rows`, without the separating axis test.
    """
    cap = 2 * max_fv + 8
    sep = np.empty(2 * max_faces, dtype=np.float64)
    eg = np.empty((max_edges, 6))  # b's edges: direction, start
    gb = np.empty((max_edges, 2), dtype=np.int64)  # b's edges: their two faces (local)
    nv_ = np.empty((max_faces, max_edges))  # n.v: a's face normals . b's edge arcs
    mu_ = np.empty(max_faces)  # m.u: b's face normals . one edge arc of a
    PX = np.empty((2, cap))  # clipping buffers: coordinates ...
    PY = np.empty((2, cap))
    PZ = np.empty((2, cap))
    LT = np.empty((2, cap), dtype=np.int64)  # ... label (type, i1, i2) of the point's origin ...
    L1 = np.empty((2, cap), dtype=np.int64)
    L2 = np.empty((2, cap), dtype=np.int64)
    ET = np.empty((2, cap), dtype=np.int64)  # ... and of its outgoing edge (0 incident edge, 1 side)
    EI = np.empty((2, cap), dtype=np.int64)
    dd = np.empty(cap)  # signed distances to the current side plane
    GP = np.empty(cap)  # gaps of the clipped points
    sx = np.empty(max_fv)
    sy = np.empty(max_fv)
    sz = np.empty(max_fv)
    so = np.empty(max_fv)
    keep = np.empty(cap, dtype=np.int64)
    passing = np.empty(max_edges + 1, dtype=np.int64)  # b's edges passing the Gauss-map test
    m = row0
    for k in range(p0, p1):
        a = pairs[k, 0]
        b = pairs[k, 1]
        if pface[k, 0] >= 0:
            m = _face_rows(a, b, pface[k, 0], pface[k, 1], m, vw, nw, dw, vertex_start, face_start, face_loop_start,
                           face_vertices, alert, cos_face, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind)
            continue
        L = max(radius[a], radius[b])
        slop = rel_slop * L
        tie = rel_tie * L
        fa0, fa1 = face_start[a], face_start[a + 1]
        fb0, fb1 = face_start[b], face_start[b + 1]
        va0, va1 = vertex_start[a], vertex_start[a + 1]
        vb0, vb1 = vertex_start[b], vertex_start[b + 1]
        nfa = fa1 - fa0
        # ---- face axes of a: normal of a, body b beyond it
        best_face = -np.inf
        bf = -1
        out = False
        for f in range(fa0, fa1):
            nx, ny, nz = nw[f, 0], nw[f, 1], nw[f, 2]
            s = np.inf
            for v in range(vb0, vb1):
                d = nx * vw[v, 0] + ny * vw[v, 1] + nz * vw[v, 2]
                if d < s:
                    s = d
            s -= dw[f]
            if s > alert:
                out = True
                break
            sep[f - fa0] = s
            if s > best_face:
                best_face = s
                bf = f
        if out:
            continue
        # ---- face axes of b: normal of b, body a beyond it
        for f in range(fb0, fb1):
            nx, ny, nz = nw[f, 0], nw[f, 1], nw[f, 2]
            s = np.inf
            for v in range(va0, va1):
                d = nx * vw[v, 0] + ny * vw[v, 1] + nz * vw[v, 2]
                if d < s:
                    s = d
            s -= dw[f]
            if s > alert:
                out = True
                break
            sep[nfa + f - fb0] = s
            if s > best_face:
                best_face = s
                bf = f
        if out:
            continue
        # ---- edge-edge axes, only for edge pairs that build a face of the Minkowski
        #      difference (their arcs cross on the Gauss map; Gregorius 2013, "The
        #      separating axis test between convex polyhedra", GDC): separation = n.(P_b - P_a)
        #      with n = e_a x e_b oriented away from a's centre
        best_edge = -np.inf
        be_a = -1
        be_b = -1
        ben_x = ben_y = ben_z = 0.0
        ea0, ea1 = edge_start[a], edge_start[a + 1]
        eb0, eb1 = edge_start[b], edge_start[b + 1]
        # Upper bound of the distance: the closest pair of vertices. When a face axis is
        # within tie of it, no edge axis can beat the faces by more than tie: skip them.
        d2min = np.inf
        for v in range(va0, va1):
            x, y, z = vw[v, 0], vw[v, 1], vw[v, 2]
            for u in range(vb0, vb1):
                d2 = (vw[u, 0] - x) ** 2 + (vw[u, 1] - y) ** 2 + (vw[u, 2] - z) ** 2
                if d2 < d2min:
                    d2min = d2
        ub = np.sqrt(d2min)
        run_edges = best_face < ub - tie
        if run_edges and 0.0 <= best_face <= alert - tie:
            # Also skip them when the other body's support vertex along the best face axis lies
            # above that face: then the distance is best_face itself, no edge axis can beat it
            # (nor separate by more than alert): the points are those the edge axes would give.
            if bf < fa1:
                ov0, ov1 = vb0, vb1
            else:
                ov0, ov1 = va0, va1
            nx, ny, nz = nw[bf, 0], nw[bf, 1], nw[bf, 2]
            vs_ = -1
            hs_ = np.inf
            for v in range(ov0, ov1):
                d = nx * vw[v, 0] + ny * vw[v, 1] + nz * vw[v, 2]
                if d < hs_:
                    hs_ = d
                    vs_ = v
            above = True
            l0, l1 = face_loop_start[bf], face_loop_start[bf + 1]
            for t in range(l0, l1):
                v0 = face_vertices[t]
                v1 = face_vertices[t + 1] if t + 1 < l1 else face_vertices[l0]
                ex = vw[v1, 0] - vw[v0, 0]
                ey = vw[v1, 1] - vw[v0, 1]
                ez = vw[v1, 2] - vw[v0, 2]
                if ((ey * nz - ez * ny) * (vw[vs_, 0] - vw[v0, 0]) + (ez * nx - ex * nz) * (vw[vs_, 1] - vw[v0, 1])
                        + (ex * ny - ey * nx) * (vw[vs_, 2] - vw[v0, 2])) > 0.0:
                    above = False
                    break
            if above:
                run_edges = False
        if run_edges:
            # Gauss-map test of edge pair (ea, eb) (arcs n1 n2 of a, -m1 -m2 of b cross): with
            # u = n2 x n1 and v = m2 x m1, cba = -m1.u, dba = -m2.u, adc = n1.v, bdc = n2.v;
            # the face-edge products m.u and n.v are computed once per pair of bodies
            neb = eb1 - eb0
            for eb in range(eb0, eb1):  # b's edges: faces (local), n.v per face n of a, direction, start
                g1, g2 = edge_faces[eb, 0], edge_faces[eb, 1]
                t = eb - eb0
                gb[t, 0] = g1 - fb0
                gb[t, 1] = g2 - fb0
                vx = nw[g2, 1] * nw[g1, 2] - nw[g2, 2] * nw[g1, 1]
                vy = nw[g2, 2] * nw[g1, 0] - nw[g2, 0] * nw[g1, 2]
                vz = nw[g2, 0] * nw[g1, 1] - nw[g2, 1] * nw[g1, 0]
                for f in range(fa0, fa1):
                    nv_[f - fa0, t] = nw[f, 0] * vx + nw[f, 1] * vy + nw[f, 2] * vz
                j0, j1 = edges[eb, 0], edges[eb, 1]
                eg[t, 0] = vw[j1, 0] - vw[j0, 0]
                eg[t, 1] = vw[j1, 1] - vw[j0, 1]
                eg[t, 2] = vw[j1, 2] - vw[j0, 2]
                eg[t, 3] = vw[j0, 0]
                eg[t, 4] = vw[j0, 1]
                eg[t, 5] = vw[j0, 2]
            cax, cay, caz = pos[a, 0], pos[a, 1], pos[a, 2]
            for ea in range(ea0, ea1):
                fa_1, fa_2 = edge_faces[ea, 0], edge_faces[ea, 1]
                n1x, n1y, n1z = nw[fa_1, 0], nw[fa_1, 1], nw[fa_1, 2]
                n2x, n2y, n2z = nw[fa_2, 0], nw[fa_2, 1], nw[fa_2, 2]
                bax = n2y * n1z - n2z * n1y  # b x a with a = n1, b = n2
                bay = n2z * n1x - n2x * n1z
                baz = n2x * n1y - n2y * n1x
                for f in range(fb0, fb1):
                    mu_[f - fb0] = nw[f, 0] * bax + nw[f, 1] * bay + nw[f, 2] * baz
                i0, i1 = edges[ea, 0], edges[ea, 1]
                p0x, p0y, p0z = vw[i0, 0], vw[i0, 1], vw[i0, 2]
                ux = vw[i1, 0] - p0x
                uy = vw[i1, 1] - p0y
                uz = vw[i1, 2] - p0z
                uu = ux * ux + uy * uy + uz * uz
                # the Gauss-map tests of all of b's edges first, branch-free, then the passing ones:
                # cba dba < 0, adc bdc < 0, cba bdc > 0 (signs exact: cba = -m1.u, dba = -m2.u)
                k1 = fa_1 - fa0
                k2 = fa_2 - fa0
                npass = 0
                for t in range(neb):
                    s1 = mu_[gb[t, 0]]
                    s2 = mu_[gb[t, 1]]
                    r1 = nv_[k1, t]
                    r2 = nv_[k2, t]
                    passing[npass] = t
                    npass += (s1 * s2 < 0.0) & (r1 * r2 < 0.0) & (s1 * r2 < 0.0)
                for tt in range(npass):
                    t = passing[tt]
                    wx, wy, wz = eg[t, 0], eg[t, 1], eg[t, 2]
                    cx = uy * wz - uz * wy
                    cy = uz * wx - ux * wz
                    cz = ux * wy - uy * wx
                    cc = cx * cx + cy * cy + cz * cz
                    if cc <= 1e-20 * uu * (wx * wx + wy * wy + wz * wz):
                        continue  # parallel edges: the axis is a face normal (tested above)
                    inv = 1.0 / np.sqrt(cc)
                    cx *= inv
                    cy *= inv
                    cz *= inv
                    if cx * (p0x - cax) + cy * (p0y - cay) + cz * (p0z - caz) < 0.0:
                        cx, cy, cz = -cx, -cy, -cz
                    s = cx * (eg[t, 3] - p0x) + cy * (eg[t, 4] - p0y) + cz * (eg[t, 5] - p0z)
                    if s > alert:
                        out = True
                        break
                    if s > best_edge:
                        best_edge = s
                        be_a = ea
                        be_b = eb0 + t
                        ben_x, ben_y, ben_z = cx, cy, cz
                if out:
                    break
            if out:
                continue
        # ---- edge-edge contact
        if be_a >= 0 and best_edge > best_face + tie:
            i0, i1 = edges[be_a, 0], edges[be_a, 1]
            j0, j1 = edges[be_b, 0], edges[be_b, 1]
            s, t = _segments_closest(vw[i0, 0], vw[i0, 1], vw[i0, 2], vw[i1, 0], vw[i1, 1], vw[i1, 2],
                                     vw[j0, 0], vw[j0, 1], vw[j0, 2], vw[j1, 0], vw[j1, 1], vw[j1, 2])
            ax = vw[i0, 0] + s * (vw[i1, 0] - vw[i0, 0])
            ay = vw[i0, 1] + s * (vw[i1, 1] - vw[i0, 1])
            az = vw[i0, 2] + s * (vw[i1, 2] - vw[i0, 2])
            bx = vw[j0, 0] + t * (vw[j1, 0] - vw[j0, 0])
            by = vw[j0, 1] + t * (vw[j1, 1] - vw[j0, 1])
            bz = vw[j0, 2] + t * (vw[j1, 2] - vw[j0, 2])
            if best_edge >= 0.0:
                g = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2)
            else:
                g = best_edge
            if g > alert:
                continue
            _row(m, a, b, 0.5 * (ax + bx), 0.5 * (ay + by), 0.5 * (az + bz), ben_x, ben_y, ben_z, g, 0.0,
                 _pack(a, b, 0, 3, be_a - ea0, be_b - eb0), 2, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key,
                 o_kind)
            m += 1
            continue
        # ---- face contact: reference face by alignment among the tied best faces
        thr = best_face - tie
        ref = -1
        inc = -1
        ref_on_b = 0
        best_al = -np.inf
        for side in range(2):
            if side == 0:
                r0, r1, i0_, i1_, off = fa0, fa1, fb0, fb1, 0
            else:
                r0, r1, i0_, i1_, off = fb0, fb1, fa0, fa1, nfa
            for f in range(r0, r1):
                if sep[off + f - r0] < thr:
                    continue
                nx, ny, nz = nw[f, 0], nw[f, 1], nw[f, 2]
                gbest = -1
                al = -np.inf
                for g_ in range(i0_, i1_):
                    d = -(nx * nw[g_, 0] + ny * nw[g_, 1] + nz * nw[g_, 2])
                    if d > al + 1e-12:
                        al = d
                        gbest = g_
                if al > best_al + 1e-12:
                    best_al = al
                    ref = f
                    inc = gbest
                    ref_on_b = side
        if ref_on_b == 0:
            rb, ib = a, b
        else:
            rb, ib = b, a
        rv0 = vertex_start[rb]
        iv0 = vertex_start[ib]
        re0 = edge_start[rb]
        ie0 = edge_start[ib]
        nfx, nfy, nfz = nw[ref, 0], nw[ref, 1], nw[ref, 2]
        dref = dw[ref]
        # side planes of the reference face (outward, unit)
        rl0, rl1 = face_loop_start[ref], face_loop_start[ref + 1]
        nr = rl1 - rl0
        for k in range(nr):
            v0 = face_vertices[rl0 + k]
            v1 = face_vertices[rl0 + (k + 1) % nr]
            ex = vw[v1, 0] - vw[v0, 0]
            ey = vw[v1, 1] - vw[v0, 1]
            ez = vw[v1, 2] - vw[v0, 2]
            cx = ey * nfz - ez * nfy
            cy = ez * nfx - ex * nfz
            cz = ex * nfy - ey * nfx
            inv = 1.0 / np.sqrt(cx * cx + cy * cy + cz * cz)
            sx[k] = cx * inv
            sy[k] = cy * inv
            sz[k] = cz * inv
            so[k] = sx[k] * vw[v0, 0] + sy[k] * vw[v0, 1] + sz[k] * vw[v0, 2]
        # incident polygon with feature labels (ping-pong buffers [cur] -> [1 - cur])
        cur = 0
        il0, il1 = face_loop_start[inc], face_loop_start[inc + 1]
        npoly = il1 - il0
        for k in range(npoly):
            v = face_vertices[il0 + k]
            PX[0, k] = vw[v, 0]
            PY[0, k] = vw[v, 1]
            PZ[0, k] = vw[v, 2]
            LT[0, k] = 0
            L1[0, k] = v - iv0
            L2[0, k] = ref - face_start[rb]
            ET[0, k] = 0  # outgoing edge: an incident edge
            EI[0, k] = face_edges[il0 + k] - ie0
        inc_local = inc - face_start[ib]
        # Sutherland-Hodgman against each side plane, ping-ponging the two buffers
        for k in range(nr):
            if npoly == 0:
                break
            nq = 0
            dst = 1 - cur
            for i in range(npoly):
                dd[i] = sx[k] * PX[cur, i] + sy[k] * PY[cur, i] + sz[k] * PZ[cur, i] - so[k]
            for i in range(npoly):
                j = i + 1
                if j == npoly:
                    j = 0
                di = dd[i]
                dj = dd[j]
                # inside: within slop of the side plane; crossings are cut on the plane itself
                if di <= slop:
                    PX[dst, nq] = PX[cur, i]
                    PY[dst, nq] = PY[cur, i]
                    PZ[dst, nq] = PZ[cur, i]
                    LT[dst, nq] = LT[cur, i]
                    L1[dst, nq] = L1[cur, i]
                    L2[dst, nq] = L2[cur, i]
                    ET[dst, nq] = ET[cur, i]
                    EI[dst, nq] = EI[cur, i]
                    nq += 1
                    if dj > slop and di >= 0.0:
                        ET[dst, nq - 1] = 1  # i itself is the exit: the boundary runs along side k
                        EI[dst, nq - 1] = k
                        continue
                if (di <= slop) != (dj <= slop) and (di < 0.0 or dj < 0.0):
                    t = di / (di - dj)
                    PX[dst, nq] = PX[cur, i] + t * (PX[cur, j] - PX[cur, i])
                    PY[dst, nq] = PY[cur, i] + t * (PY[cur, j] - PY[cur, i])
                    PZ[dst, nq] = PZ[cur, i] + t * (PZ[cur, j] - PZ[cur, i])
                    if ET[cur, i] == 0:  # incident edge crossing side k
                        LT[dst, nq] = 2
                        L1[dst, nq] = face_edges[rl0 + k] - re0
                        L2[dst, nq] = EI[cur, i]
                    else:  # along side EI[cur, i], meeting side k: a reference vertex
                        kk = EI[cur, i]
                        if k == (kk + 1) % nr:
                            vv = face_vertices[rl0 + k]
                        elif kk == (k + 1) % nr:
                            vv = face_vertices[rl0 + kk]
                        else:
                            vv = face_vertices[rl0 + k]
                        LT[dst, nq] = 1
                        L1[dst, nq] = vv - rv0
                        L2[dst, nq] = inc_local
                    if di <= slop:  # leaving: the next segment runs along side k
                        ET[dst, nq] = 1
                        EI[dst, nq] = k
                    else:  # entering: continues along i's outgoing edge
                        ET[dst, nq] = ET[cur, i]
                        EI[dst, nq] = EI[cur, i]
                    nq += 1
            cur = dst
            npoly = nq
        # merge points closer than slop (keep the lower label type)
        if npoly > 1:
            s2 = slop * slop
            nk = 1
            for i in range(1, npoly):
                dx = PX[cur, i] - PX[cur, nk - 1]
                dy = PY[cur, i] - PY[cur, nk - 1]
                dz = PZ[cur, i] - PZ[cur, nk - 1]
                if dx * dx + dy * dy + dz * dz <= s2:
                    if LT[cur, i] < LT[cur, nk - 1]:
                        LT[cur, nk - 1] = LT[cur, i]
                        L1[cur, nk - 1] = L1[cur, i]
                        L2[cur, nk - 1] = L2[cur, i]
                        PX[cur, nk - 1] = PX[cur, i]
                        PY[cur, nk - 1] = PY[cur, i]
                        PZ[cur, nk - 1] = PZ[cur, i]
                    continue
                PX[cur, nk] = PX[cur, i]
                PY[cur, nk] = PY[cur, i]
                PZ[cur, nk] = PZ[cur, i]
                LT[cur, nk] = LT[cur, i]
                L1[cur, nk] = L1[cur, i]
                L2[cur, nk] = L2[cur, i]
                nk += 1
            if nk > 1:
                dx = PX[cur, nk - 1] - PX[cur, 0]
                dy = PY[cur, nk - 1] - PY[cur, 0]
                dz = PZ[cur, nk - 1] - PZ[cur, 0]
                if dx * dx + dy * dy + dz * dz <= s2:
                    if LT[cur, nk - 1] < LT[cur, 0]:
                        LT[cur, 0] = LT[cur, nk - 1]
                        L1[cur, 0] = L1[cur, nk - 1]
                        L2[cur, 0] = L2[cur, nk - 1]
                        PX[cur, 0] = PX[cur, nk - 1]
                        PY[cur, 0] = PY[cur, nk - 1]
                        PZ[cur, 0] = PZ[cur, nk - 1]
                    nk -= 1
            npoly = nk
        sgn = 1.0 if ref_on_b == 0 else -1.0
        # ---- gaps, area, selection
        area = 0.0
        for i in range(1, npoly - 1):
            ux = PX[cur, i] - PX[cur, 0]
            uy = PY[cur, i] - PY[cur, 0]
            uz = PZ[cur, i] - PZ[cur, 0]
            wx = PX[cur, i + 1] - PX[cur, 0]
            wy = PY[cur, i + 1] - PY[cur, 0]
            wz = PZ[cur, i + 1] - PZ[cur, 0]
            area += nfx * (uy * wz - uz * wy) + nfy * (uz * wx - ux * wz) + nfz * (ux * wy - uy * wx)
        area = 0.5 * abs(area)
        nkeep = 0
        for i in range(npoly):
            g = nfx * PX[cur, i] + nfy * PY[cur, i] + nfz * PZ[cur, i] - dref
            GP[i] = g
            if g <= alert:
                keep[nkeep] = i
                nkeep += 1
        # ---- the incident body's support (deepest) vertex along the reference normal and
        #      its closest point on the reference face: the fall-back point, and an extra
        #      point when the clip dropped it (it lies off the incident face, or outside the
        #      side planes), so the pair's penetration is always reported
        vbest = -1
        hmin = np.inf
        for v in range(iv0, vertex_start[ib + 1]):
            h = nfx * vw[v, 0] + nfy * vw[v, 1] + nfz * vw[v, 2] - dref
            if h < hmin:
                hmin = h
                vbest = v
        x, y, z = vw[vbest, 0], vw[vbest, 1], vw[vbest, 2]
        cxp, cyp, czp = x - hmin * nfx, y - hmin * nfy, z - hmin * nfz
        inside = True
        for k in range(nr):
            if sx[k] * cxp + sy[k] * cyp + sz[k] * czp - so[k] > 0.0:
                inside = False
                break
        if not inside:
            dbest = np.inf
            for k in range(nr):
                v0 = face_vertices[rl0 + k]
                v1 = face_vertices[rl0 + (k + 1) % nr]
                ex = vw[v1, 0] - vw[v0, 0]
                ey = vw[v1, 1] - vw[v0, 1]
                ez = vw[v1, 2] - vw[v0, 2]
                ee = ex * ex + ey * ey + ez * ez
                t = ((x - vw[v0, 0]) * ex + (y - vw[v0, 1]) * ey + (z - vw[v0, 2]) * ez) / ee
                t = min(max(t, 0.0), 1.0)
                qx0 = vw[v0, 0] + t * ex
                qy0 = vw[v0, 1] + t * ey
                qz0 = vw[v0, 2] + t * ez
                d2 = (x - qx0) ** 2 + (y - qy0) ** 2 + (z - qz0) ** 2
                if d2 < dbest:
                    dbest = d2
                    cxp, cyp, czp = qx0, qy0, qz0
        if hmin >= 0.0:
            gv = np.sqrt((x - cxp) ** 2 + (y - cyp) ** 2 + (z - czp) ** 2)
        else:
            gv = hmin
        # that vertex's point: midpoint with its closest point, area 0, kind vertex, key type 0
        vkey = _pack(a, b, ref_on_b, 0, vbest - iv0, ref - face_start[rb])
        if nkeep == 0:
            # ---- fall-back (empty clip, or no clipped point within alert): that vertex point
            if gv > alert:
                continue
            _row(m, a, b, 0.5 * (x + cxp), 0.5 * (y + cyp), 0.5 * (z + czp), sgn * nfx, sgn * nfy, sgn * nfz, gv, 0.0,
                 vkey, 1, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind)
            m += 1
            continue
        # extra point: the support vertex when it is deeper than every clipped point by more
        # than tie (then it is not a clipped point: its type-0 key is free); stored after the
        # polygon, at index npoly, with area 0
        gmin = np.inf
        for t_ in range(nkeep):
            gmin = min(gmin, GP[keep[t_]])
        iextra = -1
        if gv < gmin - tie and gv <= alert:
            iextra = npoly
            PX[cur, npoly] = x
            PY[cur, npoly] = y
            PZ[cur, npoly] = z
            LT[cur, npoly] = 0
            L1[cur, npoly] = vbest - iv0
            L2[cur, npoly] = ref - face_start[rb]
            GP[npoly] = gv
            keep[nkeep] = npoly
            nkeep += 1
            npoly += 1
        if nkeep > 4:
            # 1: deepest (first within tie); 2: farthest from 1; 3: largest triangle; 4: largest outside
            k1 = keep[0]
            for t_ in range(nkeep):
                i = keep[t_]
                if GP[i] < GP[k1] - tie:
                    k1 = i
            k2 = -1
            dbest = -1.0
            for t_ in range(nkeep):
                i = keep[t_]
                d2 = (PX[cur, i] - PX[cur, k1]) ** 2 + (PY[cur, i] - PY[cur, k1]) ** 2 + (PZ[cur, i] - PZ[cur, k1]) ** 2
                if d2 > dbest:
                    dbest = d2
                    k2 = i
            ux, uy, uz = PX[cur, k2] - PX[cur, k1], PY[cur, k2] - PY[cur, k1], PZ[cur, k2] - PZ[cur, k1]
            k3 = -1
            abest = -1.0
            a3 = 0.0
            for t_ in range(nkeep):
                i = keep[t_]
                wx, wy, wz = PX[cur, i] - PX[cur, k1], PY[cur, i] - PY[cur, k1], PZ[cur, i] - PZ[cur, k1]
                sa = nfx * (uy * wz - uz * wy) + nfy * (uz * wx - ux * wz) + nfz * (ux * wy - uy * wx)
                if abs(sa) > abest:
                    abest = abs(sa)
                    k3 = i
                    a3 = sa
            orient = 1.0 if a3 >= 0.0 else -1.0
            k4 = -1
            obest = 0.0
            for t_ in range(nkeep):
                i = keep[t_]
                if i == k1 or i == k2 or i == k3:
                    continue
                emin = np.inf
                for (e0, e1) in ((k1, k2), (k2, k3), (k3, k1)):
                    ux2, uy2, uz2 = PX[cur, e1] - PX[cur, e0], PY[cur, e1] - PY[cur, e0], PZ[cur, e1] - PZ[cur, e0]
                    wx, wy, wz = PX[cur, i] - PX[cur, e0], PY[cur, i] - PY[cur, e0], PZ[cur, i] - PZ[cur, e0]
                    sa = orient * (nfx * (uy2 * wz - uz2 * wy) + nfy * (uz2 * wx - ux2 * wz)
                                   + nfz * (ux2 * wy - uy2 * wx))
                    if sa < emin:
                        emin = sa
                if -emin > obest:
                    obest = -emin
                    k4 = i
            nk = 0
            for i in range(npoly):
                if i == k1 or i == k2 or i == k3 or i == k4:
                    keep[nk] = i
                    nk += 1
            nkeep = nk
        face = best_al >= cos_face
        nclip = 0
        for t_ in range(nkeep):
            if keep[t_] != iextra:
                nclip += 1
        per = area / nclip if face else 0.0
        kind = 0 if face else 1
        for t_ in range(nkeep):
            i = keep[t_]
            g = GP[i]
            if i == iextra:  # the support vertex: as the fall-back point
                _row(m, a, b, 0.5 * (x + cxp), 0.5 * (y + cyp), 0.5 * (z + czp), sgn * nfx, sgn * nfy, sgn * nfz, g,
                     0.0, vkey, 1, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind)
            else:
                _row(m, a, b, PX[cur, i] - 0.5 * g * nfx, PY[cur, i] - 0.5 * g * nfy, PZ[cur, i] - 0.5 * g * nfz,
                     sgn * nfx, sgn * nfy, sgn * nfz, g, per, _pack(a, b, ref_on_b, LT[cur, i], L1[cur, i], L2[cur, i]),
                     kind, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind)
            m += 1
    return m


@njit(**NJIT_PARALLEL)
def _narrow_parallel(pairs, pface, bounds, pos, vw, nw, dw, vertex_start, face_start, face_loop_start, face_vertices,
                     face_edges, edge_start, edges, edge_faces, radius, alert, rel_slop, rel_tie, cos_face, max_faces,
                     max_fv, max_edges, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind, ends):
    """Chunk c handles pairs bounds[c]:bounds[c+1] into rows from 4 * bounds[c]; ends[c] = its last row."""
    nch = bounds.shape[0] - 1
    for c in prange(nch):
        ends[c] = _narrow_chunk(pairs, pface, bounds[c], bounds[c + 1], 4 * bounds[c], pos, vw, nw, dw, vertex_start,
                                face_start, face_loop_start, face_vertices, face_edges, edge_start, edges,
                                edge_faces, radius, alert, rel_slop, rel_tie, cos_face, max_faces, max_fv,
                                max_edges, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key, o_kind)


@njit(**NJIT_PARALLEL)
def _compact(bounds, dest, a, b, p, n, t1, t2, g, ar, key, kind, a2, b2, p2, n2, t12, t22, g2, ar2, key2, kind2):
    """Move chunk c's rows (from 4 * bounds[c]) to dest[c]:dest[c + 1] of the outputs."""
    for c in prange(bounds.shape[0] - 1):
        src = 4 * bounds[c]
        for i in range(dest[c + 1] - dest[c]):
            j = dest[c] + i
            k = src + i
            a2[j] = a[k]
            b2[j] = b[k]
            g2[j] = g[k]
            ar2[j] = ar[k]
            key2[j] = key[k]
            kind2[j] = kind[k]
            for d in range(3):
                p2[j, d] = p[k, d]
                n2[j, d] = n[k, d]
                t12[j, d] = t1[k, d]
                t22[j, d] = t2[k, d]


@njit(**NJIT)
def _basis(n, t1, t2, m):
    """Row m of t1, t2 from the unit normal n[m] (Duff et al. 2017): (n, t1, t2) right-handed."""
    x, y, z = n[m, 0], n[m, 1], n[m, 2]
    sg = 1.0 if z >= 0.0 else -1.0
    aa = -1.0 / (sg + z)
    bb = x * y * aa
    t1[m, 0] = 1.0 + sg * x * x * aa
    t1[m, 1] = sg * bb
    t1[m, 2] = -sg * x
    t2[m, 0] = bb
    t2[m, 1] = sg + y * y * aa
    t2[m, 2] = -y


@njit(**NJIT)
def _row(m, a, b, px, py, pz, nx, ny, nz, g, area, key, kind, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key,
         o_kind):
    """Writes the contact point m: bodies, point, normal and its frame (:func:`_basis`), gap, area, key, kind.

    Straight-line (no branch, one return), so numba prunes the reference counting of its
    array arguments and the call costs nothing once inlined.
    """
    o_a[m] = a
    o_b[m] = b
    o_p[m, 0] = px
    o_p[m, 1] = py
    o_p[m, 2] = pz
    o_n[m, 0] = nx
    o_n[m, 1] = ny
    o_n[m, 2] = nz
    _basis(o_n, o_t1, o_t2, m)
    o_g[m] = g
    o_area[m] = area
    o_key[m] = key
    o_kind[m] = kind


@njit(**NJIT)
def _planes_kernel(fill, pos, radius, vw, nw, face_start, face_loop_start, face_vertices, face_areas, vertex_start,
                   n_bodies, ppts, pnrm, alert, cos_face, o_a, o_b, o_p, o_n, o_t1, o_t2, o_g, o_area, o_key):
    """Wall points: counts them (fill False) or writes them (fill True); returns the count."""
    nb = pos.shape[0]
    npl = ppts.shape[0]
    m = 0
    for b in range(nb):
        for k in range(npl):
            qx, qy, qz = ppts[k, 0], ppts[k, 1], ppts[k, 2]
            nx, ny, nz = pnrm[k, 0], pnrm[k, 1], pnrm[k, 2]
            dc = nx * (pos[b, 0] - qx) + ny * (pos[b, 1] - qy) + nz * (pos[b, 2] - qz)
            if dc - radius[b] > alert:
                continue
            if not fill:
                for v in range(vertex_start[b], vertex_start[b + 1]):
                    if nx * (vw[v, 0] - qx) + ny * (vw[v, 1] - qy) + nz * (vw[v, 2] - qz) <= alert:
                        m += 1
                continue
            # a face lying flat on the plane shares its area among its vertices within alert
            fbest = -1
            al = -np.inf
            for f in range(face_start[b], face_start[b + 1]):
                d = -(nx * nw[f, 0] + ny * nw[f, 1] + nz * nw[f, 2])
                if d > al + 1e-12:
                    al = d
                    fbest = f
            flat = al >= cos_face
            nin = 0
            if flat:
                for t in range(face_loop_start[fbest], face_loop_start[fbest + 1]):
                    v = face_vertices[t]
                    g = nx * (vw[v, 0] - qx) + ny * (vw[v, 1] - qy) + nz * (vw[v, 2] - qz)
                    if g <= alert:
                        nin += 1
            for v in range(vertex_start[b], vertex_start[b + 1]):
                g = nx * (vw[v, 0] - qx) + ny * (vw[v, 1] - qy) + nz * (vw[v, 2] - qz)
                if g > alert:
                    continue
                ar = 0.0
                if flat and nin > 0:
                    for t in range(face_loop_start[fbest], face_loop_start[fbest + 1]):
                        if face_vertices[t] == v:
                            ar = face_areas[fbest] / nin
                o_a[m] = b
                o_b[m] = n_bodies + k
                o_p[m, 0] = vw[v, 0] - 0.5 * g * nx
                o_p[m, 1] = vw[v, 1] - 0.5 * g * ny
                o_p[m, 2] = vw[v, 2] - 0.5 * g * nz
                o_n[m, 0] = -nx
                o_n[m, 1] = -ny
                o_n[m, 2] = -nz
                _basis(o_n, o_t1, o_t2, m)
                o_g[m] = g
                o_area[m] = ar
                o_key[m] = _pack(b, n_bodies + k, 0, 0, v - vertex_start[b], 0)
                m += 1
    return m


@njit(**NJIT)
def _frames(n, t1, t2):
    """Duff et al. (2017) orthonormal basis: (n, t1, t2) right-handed."""
    for i in range(n.shape[0]):
        _basis(n, t1, t2, i)


# ---------------------------------------------------------------------- typed wrappers
def contact_frames(normals) -> tuple[np.ndarray, np.ndarray]:
    """Tangents (t1, t2), each (m, 3), such that (n, t1, t2) is right-handed orthonormal.

    Duff, Burgess, Christensen, Hery, Kensler, Liani, Villemin (2017), "Building an
    orthonormal basis, revisited", JCGT 6(1): a deterministic function of n.
    """
    n = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 3)
    t1 = np.empty_like(n)
    t2 = np.empty_like(n)
    _frames(n, t1, t2)
    return t1, t2


def _alloc(rows: int):
    """Fresh output arrays (only the rows written are touched, hence paged in)."""
    return (np.empty(rows, dtype=np.int64), np.empty(rows, dtype=np.int64), np.empty((rows, 3)),
            np.empty((rows, 3)), np.empty((rows, 3)), np.empty((rows, 3)), np.empty(rows), np.empty(rows),
            np.empty(rows, dtype=np.int64), np.empty(rows, dtype=np.int8))


@dataclass(frozen=True, eq=False)
class _World:
    positions: np.ndarray  # (n, 3)
    vertices: np.ndarray  # (nv, 3)
    normals: np.ndarray  # (nf, 3)
    offsets: np.ndarray  # (nf,)
    lo: np.ndarray  # (n, 3) inflated boxes
    hi: np.ndarray


def _check_pose(shapes: ShapeTable, positions, rotations, alert):
    if not isinstance(shapes, ShapeTable):
        raise GeometryError(f"shapes must be a ShapeTable, got {type(shapes).__name__}")
    n = shapes.n_bodies
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    rot = np.ascontiguousarray(rotations, dtype=np.float64)
    if pos.shape != (n, 3):
        raise GeometryError(f"positions must have shape ({n}, 3), got {pos.shape}")
    if rot.shape != (n, 3, 3):
        raise GeometryError(f"rotations must have shape ({n}, 3, 3), got {rot.shape}")
    if not np.all(np.isfinite(pos)):
        raise GeometryError(f"positions must be finite (body {int(np.argmin(np.isfinite(pos).all(1)))})")
    if not np.all(np.isfinite(rot)):
        raise GeometryError("rotations must be finite")
    alert = float(alert)
    if not (np.isfinite(alert) and alert >= 0):
        raise GeometryError(f"alert must be a finite distance >= 0 (m), got {alert!r}")
    return pos, rot, alert


def _world_geometry(shapes: ShapeTable, pos, rot, alert, opts: DetectionOptions) -> _World:
    vw = np.empty_like(shapes.vertices)
    nw = np.empty_like(shapes.face_normals)
    dw = np.empty_like(shapes.face_offsets)
    n = shapes.n_bodies
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    margin = 0.5 * alert + 2.0 * opts.rel_slop * float(shapes.radius.max()) * (1.0 + 1e-12)
    err = _world(shapes.vertices, shapes.vertex_start, shapes.face_normals, shapes.face_offsets,
                 shapes.face_start, pos, rot, margin, vw, nw, dw, lo, hi)
    if err > 1e-6:
        raise GeometryError(f"rotations must be orthonormal: max |R^T R - 1| = {err:.3g}")
    return _World(pos, vw, nw, dw, lo, hi)


def broad_phase(shapes: ShapeTable, positions, rotations, alert: float,
                options: DetectionOptions | None = None, *, groups=None) -> np.ndarray:
    """Candidate body pairs whose boxes, inflated by alert / 2 (+ slop), overlap.

    Parameters
    ----------
    shapes : ShapeTable
    positions : (n, 3) float, m
        Body origins (centroids), world frame.
    rotations : (n, 3, 3) float
        Body-to-world rotations.
    alert : float, m
    options : DetectionOptions, optional
    groups : (n,) int array_like, optional
        Group of each body (0 <= groups < n): pairs inside a group are left out, and
        never tested (two-level broad phase, see :func:`detect`).

    Returns
    -------
    pairs : (k, 2) int64, rows (i, j) with i < j, sorted lexicographically.
    """
    opts = options or DetectionOptions()
    pos, rot, alert = _check_pose(shapes, positions, rotations, alert)
    g = _check_groups(groups, shapes.n_bodies)
    return _broad(_world_geometry(shapes, pos, rot, alert, opts), shapes.n_bodies, opts, g, shapes, alert)


def _broad(w: _World, n: int, opts: DetectionOptions, groups=None, shapes: ShapeTable | None = None,
           alert: float = 0.0) -> np.ndarray:
    mode = opts.broad
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    if groups is not None:
        g, n_groups = groups
        if mode == "auto":
            mode = "all" if n_groups < opts.all_pairs_below else "grid"
        _, _, gp, lst, loff, nf_, ng_, off = _group_setup(w.lo, w.hi, g, n_groups, mode == "grid")
        nq = gp.shape[0]
        buf = np.empty((int(off[-1]), 2), dtype=np.int64)
        fac = _reach_factor(shapes) * opts.rel_slop
        args = (lst, loff, nf_, ng_, off, w.lo, w.hi, w.positions, w.vertices, shapes.vertex_start, shapes.radius,
                alert, fac, buf)
        nthreads = numba.get_num_threads() if opts.parallel else 1
        if nthreads > 1 and nq >= PARALLEL_MIN_GROUP_PAIRS:
            bounds = np.linspace(0, nq, PARALLEL_CHUNKS * nthreads + 1).astype(np.int64)
            ends = np.empty(bounds.size - 1, dtype=np.int64)
            with _dynamic_chunks():
                _group_parallel(bounds, *args, ends)
            starts = off[bounds[:-1]]
        else:
            ends = np.array([_group_chunk(0, nq, *args)], dtype=np.int64)
            starts = np.zeros(1, dtype=np.int64)
        return _group_finish(buf, starts, ends, n)
    if mode == "auto":
        mode = "all" if n < opts.all_pairs_below else "grid"
    if mode == "all":
        return _all_pairs(w.lo, w.hi)
    return _grid_pairs(w.lo, w.hi)


_REACH = weakref.WeakKeyDictionary()
_FACE_BODY = weakref.WeakKeyDictionary()


def _face_body(shapes: ShapeTable) -> np.ndarray:
    """(nf,) int64: the body of each face (cached per table)."""
    fb = _FACE_BODY.get(shapes)
    if fb is None:
        fb = np.repeat(np.arange(shapes.n_bodies, dtype=np.int64), np.diff(shapes.face_start))
        fb.setflags(write=False)
        _FACE_BODY[shapes] = fb
    return fb


def _reach_factor(shapes: ShapeTable) -> float:
    """Bound c of the distance (in slops) beyond alert at which the narrow phase can report a point.

    A clipped point lies within ``slop`` of every side plane of the reference face, hence
    within slop / sin(theta / 2) of the face, theta its smallest angle; merging moves it
    by slop at most: c = 1 / sin(theta_min / 2) + 2 over all faces of the table (cached
    per table). Edge, vertex and wall points are exact (their gap is >= the distance).
    """
    c = _REACH.get(shapes)
    if c is None:
        fls, fv, V = shapes.face_loop_start, shapes.face_vertices, shapes.vertices
        nl = np.diff(fls)
        f = np.repeat(np.arange(nl.size), nl)
        pos = np.arange(fv.size) - fls[f]
        prev = fv[fls[f] + (pos - 1) % nl[f]]
        nxt = fv[fls[f] + (pos + 1) % nl[f]]
        u = V[prev] - V[fv]
        v = V[nxt] - V[fv]
        cos = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        # sin(theta / 2) of the sharpest corner, sqrt((1 - cos theta) / 2) (no libm call)
        half = float(np.sqrt(0.5 * (1.0 - np.clip(cos, -1.0, 1.0).max()))) if cos.size else 1.0
        c = 1.0 / max(half, 1e-12) + 2.0
        _REACH[shapes] = c
    return c


def _check_groups(groups, n):
    """(groups as contiguous int64, number of groups) or None."""
    if groups is None:
        return None
    g = np.ascontiguousarray(groups, dtype=np.int64).reshape(-1)
    if g.shape != (n,):
        raise GeometryError(f"groups must have shape ({n},), one per body, got {np.shape(groups)}")
    if n and (g.min() < 0 or g.max() >= n):
        raise GeometryError(f"groups must be in [0, {n}), got range [{g.min()}, {g.max()}]")
    return g, (int(g.max()) + 1 if n else 0)


@njit(**NJIT)
def _extra_rows(n, face_body, face_loop_start, include_pairs, face_contacts, pairs, faces):
    """Prescribed pairs as rows (i < j) with their faces (-1 for include_pairs), checked.

    Returns 0 when the rows are valid and sorted, 1 valid but unsorted, or -(k + 1)
    for the first bad row k (-(1 + k) with k counted over include_pairs then
    face_contacts), -10**18 - k for a face contact on one body, -2 * 10**18 - k for an
    incident face of more than 4 vertices.
    """
    ni = include_pairs.shape[0]
    nfc = face_contacts.shape[0]
    nf = face_body.shape[0]
    status = 0
    for k in range(ni):
        i, j = include_pairs[k, 0], include_pairs[k, 1]
        if i < 0 or j < 0 or i >= n or j >= n or i == j:
            return -(k + 1)
        pairs[k, 0] = min(i, j)
        pairs[k, 1] = max(i, j)
        faces[k, 0] = -1
        faces[k, 1] = -1
    for k in range(nfc):
        fr, fi = face_contacts[k, 0], face_contacts[k, 1]
        if fr < 0 or fi < 0 or fr >= nf or fi >= nf:
            return -(ni + k + 1)
        if face_loop_start[fi + 1] - face_loop_start[fi] > 4:
            return -2 * 10 ** 18 - k
        br = face_body[fr]
        bi = face_body[fi]
        if br == bi:
            return -10 ** 18 - k
        r = ni + k
        pairs[r, 0] = min(br, bi)
        pairs[r, 1] = max(br, bi)
        faces[r, 0] = fr
        faces[r, 1] = fi
    for r in range(1, ni + nfc):
        if pairs[r, 0] * n + pairs[r, 1] <= pairs[r - 1, 0] * n + pairs[r - 1, 1]:
            status = 1
    return status


def _check_extra(shapes: ShapeTable, include_pairs, face_contacts):
    """Sorted (pairs (k, 2), faces (k, 2)) of the prescribed pairs (faces -1 for include_pairs), or None."""
    n = shapes.n_bodies
    ip = np.zeros((0, 2), dtype=np.int64)
    fc = np.zeros((0, 2), dtype=np.int64)
    if include_pairs is not None and np.size(include_pairs):
        ip = np.ascontiguousarray(include_pairs, dtype=np.int64)
        if ip.ndim != 2 or ip.shape[1] != 2:
            raise GeometryError(f"include_pairs must have shape (k, 2), got {ip.shape}")
    if face_contacts is not None and np.size(face_contacts):
        fc = np.ascontiguousarray(face_contacts, dtype=np.int64)
        if fc.ndim != 2 or fc.shape[1] != 2:
            raise GeometryError(f"face_contacts must have shape (k, 2) [reference face, incident face], got {fc.shape}")
    k = ip.shape[0] + fc.shape[0]
    if k == 0:
        return None
    p = np.empty((k, 2), dtype=np.int64)
    f = np.empty((k, 2), dtype=np.int64)
    status = _extra_rows(n, _face_body(shapes), shapes.face_loop_start, ip, fc, p, f)
    if status <= -2 * 10 ** 18:
        raise GeometryError(f"face_contacts row {-status - 2 * 10 ** 18}: incident faces must have at most 4 vertices")
    if status <= -10 ** 18:
        r = -status - 10 ** 18
        raise GeometryError(f"face_contacts row {r}: faces {fc[r].tolist()} are on the same body")
    if status < 0:
        r = -status - 1
        if r < ip.shape[0]:
            raise GeometryError(f"include_pairs must be pairs of two different bodies in [0, {n}), got row {r}: "
                                f"{ip[r].tolist()}")
        nf = int(shapes.face_start[-1])
        raise GeometryError(f"face_contacts must be face indices in [0, {nf}), got row {r - ip.shape[0]}: "
                            f"{fc[r - ip.shape[0]].tolist()}")
    if status == 1:
        key = p[:, 0] * n + p[:, 1]
        o = np.argsort(key, kind="stable")
        p, f, key = np.take(p, o, axis=0), np.take(f, o, axis=0), key[o]  # take: rows ~8x faster than p[o]
        if np.any(key[1:] == key[:-1]):
            r = int(np.flatnonzero(key[1:] == key[:-1])[0])
            raise GeometryError(f"include_pairs and face_contacts name the pair {p[r].tolist()} twice")
    return p, f


def _exclude_keys(pairs_exclude, n_total):
    if pairs_exclude is None:
        return None
    ex = np.asarray(pairs_exclude, dtype=np.int64)
    if ex.size == 0:
        return None
    if ex.ndim != 2 or ex.shape[1] != 2:
        raise GeometryError(f"pairs_exclude must have shape (k, 2), got {ex.shape}")
    if ex.min() < 0 or ex.max() >= n_total:
        raise GeometryError(f"pairs_exclude indices must be in [0, {n_total}), got range [{ex.min()}, {ex.max()}]")
    lo_ = np.minimum(ex[:, 0], ex[:, 1])
    hi_ = np.maximum(ex[:, 0], ex[:, 1])
    return np.unique(lo_ * n_total + hi_)


def _filter_pairs(pairs, keys, n_total):
    if keys is None or pairs.shape[0] == 0:
        return pairs
    k = pairs[:, 0] * n_total + pairs[:, 1]
    pos = np.searchsorted(keys, k)
    pos[pos >= keys.size] = keys.size - 1
    return pairs[keys[pos] != k]


def narrow_phase(shapes: ShapeTable, positions, rotations, alert: float, pairs,
                 options: DetectionOptions | None = None) -> Contacts:
    """Contact points of the given body pairs (no walls).

    Parameters
    ----------
    shapes, positions, rotations, alert, options
        As in :func:`detect`.
    pairs : (k, 2) int array
        Body pairs with i < j (from :func:`broad_phase` or any other source).

    Returns
    -------
    Contacts
    """
    opts = options or DetectionOptions()
    pos, rot, alert = _check_pose(shapes, positions, rotations, alert)
    pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = shapes.n_bodies
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n or np.any(pairs[:, 0] >= pairs[:, 1])):
        raise GeometryError(f"pairs must be (i, j) with 0 <= i < j < {n}")
    return _narrow(shapes, _world_geometry(shapes, pos, rot, alert, opts), pairs, alert, opts)


def _narrow(shapes: ShapeTable, w: _World, pairs: np.ndarray, alert: float, opts: DetectionOptions,
            pface: np.ndarray | None = None) -> Contacts:
    n_pairs = pairs.shape[0]
    if pface is None:
        pface = np.full((n_pairs, 2), -1, dtype=np.int64)
    bufs = _alloc(4 * n_pairs + 4)
    cos_face = _fixed.cos(opts.face_angle)
    max_faces = int(np.diff(shapes.face_start).max())
    max_edges = int(np.diff(shapes.edge_start).max())
    args = (w.positions, w.vertices, w.normals, w.offsets, shapes.vertex_start, shapes.face_start,
            shapes.face_loop_start, shapes.face_vertices, shapes.face_edges, shapes.edge_start, shapes.edges,
            shapes.edge_faces, shapes.radius, alert, opts.rel_slop, opts.rel_tie, cos_face, max_faces,
            shapes.max_face_vertices, max_edges)
    nthreads = numba.get_num_threads() if opts.parallel else 1
    if nthreads > 1 and n_pairs >= PARALLEL_MIN_PAIRS:
        nch = PARALLEL_CHUNKS * nthreads
        bounds = np.linspace(0, n_pairs, nch + 1).astype(np.int64)
        ends = np.empty(nch, dtype=np.int64)
        with _dynamic_chunks():
            _narrow_parallel(pairs, pface, bounds, *args, *bufs, ends)
        counts = ends - 4 * bounds[:-1]
        dest = np.zeros(nch + 1, dtype=np.int64)
        np.cumsum(counts, out=dest[1:])
        out = _alloc(int(dest[-1]))
        _compact(bounds, dest, *bufs, *out)
    else:
        m = _narrow_chunk(pairs, pface, 0, n_pairs, 0, *args, *bufs)
        out = tuple(x[:m] for x in bufs)
    return Contacts(*out, n_bodies=shapes.n_bodies, stats={"pairs": n_pairs})


def _plane_contacts(shapes: ShapeTable, w: _World, pos, planes: Planes, alert, opts) -> Contacts:
    args = (pos, shapes.radius, w.vertices, w.normals, shapes.face_start, shapes.face_loop_start,
            shapes.face_vertices, shapes.face_areas, shapes.vertex_start, shapes.n_bodies, planes.points,
            planes.normals, alert, _fixed.cos(opts.face_angle))
    m = _planes_kernel(False, *args, *_alloc(0)[:9])
    out = _alloc(m)
    _planes_kernel(True, *args, *out[:9])
    out[9][:] = KIND_PLANE
    return Contacts(*out, n_bodies=shapes.n_bodies)


def _concat(parts, n_bodies, stats) -> Contacts:
    names = ("body_a", "body_b", "point", "normal", "t1", "t2", "gap", "area", "key", "kind")
    if len(parts) == 1:
        c = parts[0]
        return Contacts(*(getattr(c, k) for k in names), n_bodies=n_bodies, stats=stats)
    return Contacts(*(np.concatenate([getattr(c, k) for c in parts]) for k in names), n_bodies=n_bodies,
                    stats=stats)


def detect(shapes: ShapeTable, positions, rotations, alert: float, planes=None, pairs_exclude=None, *,
           groups=None, include_pairs=None, face_contacts=None, options: DetectionOptions | None = None) -> Contacts:
    """Contact points between convex bodies (and walls) within the alert distance.

    Parameters
    ----------
    shapes : ShapeTable
        Body shapes in body frames.
    positions : (n, 3) array_like, m
        World position of each body origin (its centroid).
    rotations : (n, 3, 3) array_like
        Body-to-world rotation of each body (orthonormal to 1e-6).
    alert : float, m
        Pairs and points with gap > alert give nothing (an absolute distance: about
        10 % of a grain radius is usual).
    planes : Planes or (k, 2, 3) array_like, optional
        Walls: [point, normal into the sample] per plane; wall k is body n + k.
    pairs_exclude : (k, 2) int array_like, optional
        Pairs to skip (order-free; may include walls as n + k).
    groups : (n,) int array_like, optional
        Group of each body, in [0, n) (e.g. the intact fragment of each tetrahedron of a
        breakable grain, a group of its own for every other body). Pairs of bodies of the
        same group are not candidates: the broad phase works on two levels (the boxes of
        the groups, then the bodies of overlapping groups) and never tests them.
    include_pairs : (k, 2) int array_like, optional
        Body pairs handed to the narrow phase whatever the broad phase says (pairs inside
        a group whose contacts are wanted). A pair whose boxes do not overlap gives no
        point anyway, so adding a pair never changes its points.
    face_contacts : (k, 2) int array_like, optional
        Prescribed face contacts, rows [reference face, incident face] (global face
        indices of two different bodies; incident faces of at most 4 vertices). Each
        replaces the narrow phase of its pair: one point per incident vertex within alert,
        with the point, normal, frame, gap, area, kind and key that the narrow phase gives
        when it picks these two faces and no incident vertex is clipped (two tetrahedra
        sharing a face). The pairs of ``include_pairs`` and ``face_contacts`` must be distinct.
    options : DetectionOptions, optional
        Tolerances (relative to each pair's size) and broad-phase choice.

    Returns
    -------
    Contacts
        Body-body points by increasing (a, b), then wall points. ``stats`` holds the
        number of pairs through the separating axis test (``pairs``), of prescribed face
        contacts (``face_contacts``), and the wall-clock time (s) of the broad phase (world
        geometry, boxes, grid), the narrow phase and the walls.

    Raises
    ------
    GeometryError
        Bad shapes of the inputs, non-finite values, non-orthonormal rotations,
        negative alert, too many bodies (n + walls >= 2**20), groups out of range, bad
        or repeated prescribed pairs.

    Notes
    -----
    Algorithms, tolerances, the key layout and the conventions are in the module
    docstring (:mod:`lcpgrain.dynamics.detection`).
    """
    opts = options or DetectionOptions()
    pos, rot, alert = _check_pose(shapes, positions, rotations, alert)
    if planes is not None and not isinstance(planes, Planes):
        arr = np.asarray(planes, dtype=np.float64)
        if arr.size == 0:
            planes = None
        else:
            if arr.ndim != 3 or arr.shape[1:] != (2, 3):
                raise GeometryError(f"planes must be a Planes or a (k, 2, 3) array [point, normal], got {arr.shape}")
            planes = Planes.make(arr[:, 0], arr[:, 1])
    n = shapes.n_bodies
    n_total = n + (len(planes) if planes is not None else 0)
    if n_total >= MAX_BODIES:
        raise GeometryError(f"too many bodies for the contact keys: {n_total} >= {MAX_BODIES}")
    grp = _check_groups(groups, n)
    extra = _check_extra(shapes, include_pairs, face_contacts)
    t0 = time.perf_counter()
    w = _world_geometry(shapes, pos, rot, alert, opts)
    pairs = _broad(w, n, opts, grp, shapes, alert)
    ex = _exclude_keys(pairs_exclude, n_total)
    pairs = _filter_pairs(pairs, ex, n_total)
    pface = None
    n_face = 0
    if extra is not None:
        xp, xf = extra
        if ex is not None:
            k = xp[:, 0] * n_total + xp[:, 1]
            loc = np.minimum(np.searchsorted(ex, k), ex.size - 1)
            keep = ex[loc] != k
            xp, xf = xp[keep], xf[keep]
        pairs, pface = _merge_pairs(pairs, xp, xf)
        n_face = int(np.count_nonzero(pface[:, 0] >= 0))
    t1 = time.perf_counter()
    parts = [_narrow(shapes, w, pairs, alert, opts, pface)]
    t2 = time.perf_counter()
    if planes is not None and len(planes):
        pc = _plane_contacts(shapes, w, pos, planes, alert, opts)
        if ex is not None and len(pc):
            k = pc.body_a * n_total + pc.body_b
            loc = np.minimum(np.searchsorted(ex, k), ex.size - 1)
            pc = pc.select(ex[loc] != k)
        parts.append(pc)
    t3 = time.perf_counter()
    return _concat(parts, n, {"pairs": int(pairs.shape[0]) - n_face, "face_contacts": n_face,
                              "time_broad": t1 - t0, "time_narrow": t2 - t1, "time_planes": t3 - t2})
