"""Contact problems lcpgrain builds itself (no file needed): rigid bodies in contact.

:func:`granular_problem` places ``n_bodies`` rigid spheres-like bodies of density
``rho`` in a box, joins near neighbours (and the floor) by contact points with
orthonormal frames, and assembles the global problem of one Moreau-Jean step

    M (v+ - v-) = h f_ext + H r,      u = H^T v+ + w,

with M block-diagonal (mass, inertia), f = M v- + h f_ext (gravity), and w the
gap term g / h that lets a contact open or close within the step. It has the
structure of a real NSCD step (3x3 blocks of W coupling the contacts that share
a body, rank-deficient W when contacts outnumber the body dofs), so it serves
as the built-in demo and as generated test data for the cross-checks.

:func:`pressed_cubes` is a hard case of the same form: cubes on a lattice, in face
contact (four points a face), pressed by a heavy plate; the mass ratio and the
hyperstatic face contacts make NSGS stall where Newton converges.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lcpgrain import _fixed
from lcpgrain.problem import ContactProblem, GlobalContactProblem

__all__ = ["granular_problem", "pressed_cubes", "random_local_problem", "contact_frame"]


def contact_frame(n: np.ndarray) -> np.ndarray:
    """Orthonormal right-handed frames (n, t1, t2) for unit normals.

    Parameters
    ----------
    n : (m, 3) array of unit normals.

    Returns
    -------
    (m, 3, 3) array, rows n, t1, t2. t1 is n x e, with e the axis least aligned with n.
    """
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    e = np.zeros_like(n)
    e[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    t1 = np.cross(n, e)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([n, t1, t2], axis=1)


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def granular_problem(n_bodies: int = 400, contacts_per_body: float = 3.0, mu: float = 0.3,
                     cohesion: float = 0.0, cohesive_fraction: float = 0.0, radius: float = 0.01,
                     rho: float = 2650.0, h: float = 1e-3, seed: int = 0) -> GlobalContactProblem:
    """A global contact problem of ``n_bodies`` rigid bodies (see module docstring).

    Parameters
    ----------
    n_bodies : int
        Number of rigid bodies (6 dofs each).
    contacts_per_body : float
        Target number of contacts per body (pairs of near neighbours plus the floor).
    mu : float
        Friction coefficient of every contact.
    cohesion : float
        Cohesion impulse c (N s) of the cohesive contacts.
    cohesive_fraction : float
        Fraction of contacts that are bonded (cohesive).
    radius : float
        Body radius, m (mass rho 4/3 pi R^3, inertia 2/5 m R^2).
    rho : float
        Density, kg/m^3.
    h : float
        Time step, s.
    seed : int
        Seed of every random choice.

    Returns
    -------
    GlobalContactProblem
    """
    if n_bodies < 1:
        raise ValueError(f"n_bodies must be >= 1, got {n_bodies}")
    rng = np.random.default_rng(seed)
    side = radius * 2.0 * np.ceil(np.cbrt(n_bodies))
    x = rng.uniform(0, side, size=(n_bodies, 3))
    mass = rho * 4.0 / 3.0 * np.pi * radius ** 3
    inertia = 0.4 * mass * radius ** 2
    # pairs of near neighbours
    from scipy.spatial import cKDTree
    tree = cKDTree(x)
    k = max(2, int(np.ceil(contacts_per_body)) + 1)
    _, nb = tree.query(x, k=min(k, n_bodies))
    pairs = set()
    for i in range(n_bodies):
        for j in np.atleast_1d(nb[i])[1:]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    pairs = sorted(pairs)
    n_target = int(contacts_per_body * n_bodies / 2)
    if len(pairs) > n_target:
        keep = np.sort(rng.choice(len(pairs), n_target, replace=False))
        pairs = [pairs[i] for i in keep]
    # the lowest fifth rest on the floor (one contact each, body index -1)
    floor = np.flatnonzero(x[:, 2] <= np.quantile(x[:, 2], 0.2))
    bi = np.array([p[0] for p in pairs] + [-1] * len(floor), dtype=np.int64)
    bj = np.array([p[1] for p in pairs] + floor.tolist(), dtype=np.int64)
    m = bi.size
    normals = np.empty((m, 3))
    points = np.empty((m, 3))
    for a in range(m):
        if bi[a] < 0:
            normals[a] = (0.0, 0.0, 1.0)
            points[a] = x[bj[a]] - (0.0, 0.0, radius)
        else:
            d = x[bj[a]] - x[bi[a]]
            normals[a] = d / _fixed.norm(d)
            points[a] = 0.5 * (x[bi[a]] + x[bj[a]])
    frames = contact_frame(normals)
    rows, cols, vals = [], [], []
    for a in range(m):
        F = frames[a]
        for body, sign in ((bj[a], 1.0), (bi[a], -1.0)):
            if body < 0:
                continue
            G = np.hstack([np.eye(3), -_skew(points[a] - x[body])])  # v_point = G [v; w]
            B = sign * _fixed.matmul(F, G)  # 3 x 6: rows of H^T for this contact and body
            rr, cc = np.meshgrid(np.arange(6) + 6 * body, np.arange(3) + 3 * a, indexing="ij")
            rows.append(rr.ravel()); cols.append(cc.ravel()); vals.append(B.T.ravel())
    n = 6 * n_bodies
    H = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, 3 * m))
    mdiag = np.tile(np.r_[np.full(3, mass), np.full(3, inertia)], n_bodies)
    M = sp.diags(mdiag).tocsr()
    v_minus = rng.normal(scale=0.05, size=n)
    g = np.zeros(n)
    g[2::6] = -9.81
    f = mdiag * v_minus + h * mdiag * g
    gaps = rng.uniform(-0.02, 0.2, size=m) * radius * 0.01
    w = np.zeros(3 * m)
    w[0::3] = gaps / h
    mu_a = np.full(m, float(mu))
    c = None
    if cohesion > 0 and cohesive_fraction > 0:
        c = np.where(rng.random(m) < cohesive_fraction, float(cohesion), 0.0)
    return GlobalContactProblem(M, H, f, w, mu_a, c, info={
        "title": f"lcpgrain granular_problem(n_bodies={n_bodies}, seed={seed})",
        "description": "rigid bodies with near-neighbour and floor contacts, one Moreau-Jean step",
        "math_info": "M v = f + H r, u = H^T v + w"})


def pressed_cubes(shape: tuple[int, int, int] = (2, 1, 3), side: float = 0.02, mu: float = 0.4,
                  rho: float = 2650.0, h: float = 2e-4, plate_mass: float = 1e6, plate_speed: float = 0.01,
                  jitter: float = 0.2, tilt: float = 0.05, walls: bool = False, seed: int = 0) -> GlobalContactProblem:
    """Cubes on a lattice in face contact, pressed by a heavy plate: one Moreau-Jean step.

    Every pair of lattice neighbours, the bottom layer and the floor, the top layer and
    the plate (and, with ``walls``, the outer layers and the side walls) touch on a
    face through four contact points near its corners, with the face normal slightly
    tilted: a closed, hyperstatic contact network (W rank-deficient). The plate, of
    mass ``plate_mass``, moves down at ``plate_speed``; the cubes start with small
    random velocities. The cube-to-plate mass ratio (about 1e-6 by default) is what
    makes NSGS stall.

    Parameters
    ----------
    shape : (int, int, int)
        Cubes along x, y, z.
    side : float
        Cube side, m.
    mu : float
        Friction coefficient of every contact.
    rho : float
        Cube density, kg/m^3.
    h : float
        Time step, s.
    plate_mass : float
        Plate mass, kg (its inertia that of a square plate of the pile's width).
    plate_speed : float
        Downward plate velocity before the step, m/s.
    jitter : float
        Standard deviation of the cube positions about the lattice, in sides (vertical: a fifth of it).
    tilt : float
        Standard deviation of the components added to each face normal (before normalising).
    walls : bool
        Side walls at the outer faces.
    seed : int
        Seed of every random choice.

    Returns
    -------
    GlobalContactProblem
    """
    nx, ny, nz = (int(v) for v in shape)
    if min(nx, ny, nz) < 1:
        raise ValueError(f"shape must have three entries >= 1, got {shape!r}")
    if not plate_mass > 0:
        raise ValueError(f"plate_mass must be > 0, got {plate_mass!r}")
    rng = np.random.default_rng(seed)
    a = float(side)
    cell = {}
    x = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                cell[i, j, k] = len(x)
                x.append(a * np.array([i + 0.5, j + 0.5, k + 0.5]) + jitter * a * rng.normal(size=3) * (1, 1, 0.2))
    plate = len(x)
    x.append(np.array([nx * a / 2, ny * a / 2, nz * a]))
    x = np.array(x)
    eye = np.eye(3)
    bi, bj, points, normals = [], [], [], []

    def face(lo, hi, centre, axis, sign):
        """Four points on the face of normal sign e_axis (from body lo to body hi; -1: ground)."""
        nrm = sign * eye[axis] + tilt * rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        e1, e2 = eye[(axis + 1) % 3], eye[(axis + 2) % 3]
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                bi.append(lo)
                bj.append(hi)
                points.append(centre + 0.4 * a * (s1 * e1 + s2 * e2) * (1.0 + 0.1 * rng.normal()))
                normals.append(nrm)

    for (i, j, k), b in cell.items():
        for axis, d in enumerate(eye.astype(int)):
            nb = cell.get((i + d[0], j + d[1], k + d[2]))
            if nb is not None:
                face(b, nb, 0.5 * (x[b] + x[nb]), axis, 1.0)
        if k == 0:
            face(-1, b, x[b] - (0.0, 0.0, a / 2), 2, 1.0)
        if k == nz - 1:
            face(b, plate, x[b] + (0.0, 0.0, a / 2), 2, 1.0)
        if walls:
            for axis, at, n_ax in ((0, i, nx), (1, j, ny)):
                if at == 0:
                    face(-1, b, x[b] - 0.5 * a * eye[axis], axis, 1.0)
                if at == n_ax - 1:
                    face(-1, b, x[b] + 0.5 * a * eye[axis], axis, -1.0)
    m = len(bi)
    frames = contact_frame(np.array(normals))
    rows, cols, vals = [], [], []
    for c in range(m):
        for body, sign in ((bj[c], 1.0), (bi[c], -1.0)):
            if body < 0:
                continue
            G = np.hstack([np.eye(3), -_skew(points[c] - x[body])])  # v_point = G [v; w]
            B = sign * frames[c] @ G
            rr, cc = np.meshgrid(np.arange(6) + 6 * body, np.arange(3) + 3 * c, indexing="ij")
            rows.append(rr.ravel()); cols.append(cc.ravel()); vals.append(B.T.ravel())
    n_bodies = plate + 1
    H = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(6 * n_bodies, 3 * m))
    mass = rho * a ** 3
    mdiag = np.tile(np.r_[np.full(3, mass), np.full(3, mass * a * a / 6)], n_bodies)
    mdiag[6 * plate:6 * plate + 3] = plate_mass
    mdiag[6 * plate + 3:6 * plate + 6] = plate_mass * (max(nx, ny) * a) ** 2 / 6
    v_minus = rng.normal(scale=1e-3, size=6 * n_bodies)
    v_minus[6 * plate:6 * plate + 6] = 0.0
    v_minus[6 * plate + 2] = -plate_speed
    g = np.zeros(6 * n_bodies)
    g[2::6] = -9.81
    f = mdiag * v_minus + h * mdiag * g
    return GlobalContactProblem(sp.diags(mdiag).tocsr(), H, f, np.zeros(3 * m), np.full(m, float(mu)), None, info={
        "title": f"lcpgrain pressed_cubes(shape={(nx, ny, nz)}, plate_mass={plate_mass:g}, seed={seed})",
        "description": "cubes on a lattice in four-point face contact, pressed by a heavy plate, one Moreau-Jean step",
        "math_info": "M v = f + H r, u = H^T v + w"})


def random_local_problem(m: int = 10, mu_range: tuple[float, float] = (0.0, 1.0), cohesion: float = 0.0,
                         rank_deficit: int = 0, seed: int = 0) -> ContactProblem:
    """A small local problem with W = J^T J from a random sparse J (tests, cross-checks).

    Parameters
    ----------
    m : int
        Contacts.
    mu_range : (float, float)
        Friction drawn uniformly in this range.
    cohesion : float
        Upper bound of the cohesion impulses of about a third of the contacts.
    rank_deficit : int
        J has 3m - rank_deficit rows (W rank-deficient when > 0).
    seed : int
        Seed.
    """
    rng = np.random.default_rng(seed)
    rows = max(1, 3 * m - rank_deficit)
    J = rng.normal(size=(rows, 3 * m)) * (rng.random((rows, 3 * m)) < 0.3)
    J[np.arange(min(rows, 3 * m)), np.arange(min(rows, 3 * m))] += 1.0
    W = sp.csr_matrix(J.T) @ sp.csr_matrix(J)
    q = rng.normal(size=3 * m)
    mu = rng.uniform(*mu_range, size=m)
    c = rng.uniform(0, cohesion, size=m) * (rng.random(m) < 0.33) if cohesion > 0 else None
    return ContactProblem(W, q, mu, c, info={"title": f"random_local_problem(m={m}, seed={seed})"})
