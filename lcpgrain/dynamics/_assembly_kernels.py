"""Numba kernels of the step assembly (private; plain arrays in, plain arrays out).

They build, straight from the contacts and the bodies' poses, what
:mod:`lcpgrain.dynamics.assembly` otherwise builds with scipy: J = H^T in CSR form,
W = J M^-1 J^T in 3x3 block-CSR form (and as a scalar CSR), q = J v_free + w,
and the free velocity. The mathematics is that of the assembly module docstring.

Representation of a contact a (the "slots"): at most two nodes carry mass
behind a contact, slot 0 is always body A (``node[a, 0] = A``), slot 1 is body B
(``node[a, 1] = B < n``), a force-driven wall's dof (``node[a, 1] = n + j``, j its
rank among the force-driven walls) or nothing (-1: fixed or velocity-driven
wall). ``G[a, s]`` (3 x 6) is the block of J of contact a on the dofs of its
slot s: [F_i, R^T ((p - x) x F_i)] for B, the negative for A, and for a
force-driven wall only its first column, F n_wall (the other five are zero).
The nodes' inverse masses are 1/m I_3 and the body-frame I^-1 (bodies), 1/M
(force-driven walls). With ``X[b, t, l, :] = Minv(node) G[b, t, l, :]`` (row 3b + l
of J, restricted to the node of slot t, times the node's inverse mass: a column
of M^-1 J^T),

    W_ab[i, l] = sum over the slots s of a and t of b with node[a, s] == node[b, t]
                 of G[a, s, i, :] . X[b, t, l, :].

Contacts are grouped by node with a counting sort, in increasing contact
order, so the block columns of row a are the sorted union of (at most) two
sorted lists. Each block is computed on its own.

Round-off: every sum is formed in the order in which scipy's sparse products
(J @ v, J (M^-1 J^T), M^-1 (J^T r)) form it, so the kernels reproduce the scipy
reference path bit for bit (J, W, q, w, v_free identical on 80 random scenes with
walls of every mode, and r, u, v identical over simulated steps; the tests ask
1e-13 and 1e-12) and a simulation runs identically with either backend. This holds where
scipy's compiled loops do not fuse multiply-adds (x86-64 wheels); the few terms
that the reference computes with numpy's BLAS-backed products (the driven walls'
F V and F n, the force walls' speeds) are recomputed with those very numpy calls
in :mod:`lcpgrain.dynamics.assembly`. The explicit gyroscopic torque agrees to
round-off only (numpy's einsum sums in SIMD order).
"""
from __future__ import annotations

import numpy as np
from numba import prange

from lcpgrain._numba import njit

#: W's block count from which :func:`_delassus_fill_parallel` is used (below, thread start-up costs more
#: than it saves; about 7 ms of serial fill)
PARALLEL_BLOCKS = 100_000

#: wall modes as codes for the kernels
WALL_FIXED, WALL_VELOCITY, WALL_FORCE = 0, 1, 2


@njit
def _contact_blocks(body_a, body_b, point, normal, t1, t2, x, R, n, wall_mode, wall_velocity, wall_normal,
                    wall_dof, wall_mu, mu_bodies):
    """The slots of every contact, its J blocks, w, the velocity walls' part of w and mu.

    Parameters
    ----------
    body_a, body_b : (m,) int64
        body_a < n always; body_b >= n is the wall body_b - n.
    point, normal, t1, t2 : (m, 3) float64
    x : (n, 3), R : (n, 3, 3)
        Centroids and body-to-world rotations.
    n : int
    wall_mode : (k,) int64
        WALL_FIXED, WALL_VELOCITY or WALL_FORCE.
    wall_velocity, wall_normal : (k, 3)
    wall_dof : (k,) int64
        Rank of a force-driven wall among them (-1 for the others).
    wall_mu : (k,) float64
        Friction of the contacts with each wall.
    mu_bodies : float
        Friction between bodies.

    Returns
    -------
    node : (m, 2) int64
    G : (m, 2, 3, 6) float64
    w, w_walls : (3m,) float64
    mu : (m,) float64
    """
    m = body_a.shape[0]
    node = np.full((m, 2), -1, dtype=np.int64)
    G = np.zeros((m, 2, 3, 6))
    w = np.zeros(3 * m)
    w_walls = np.zeros(3 * m)
    mu = np.empty(m)
    F = np.empty((3, 3))
    for a in range(m):
        for j in range(3):
            F[0, j] = normal[a, j]
            F[1, j] = t1[a, j]
            F[2, j] = t2[a, j]
        A = body_a[a]
        B = body_b[a]
        node[a, 0] = A
        for s in range(2):
            if s == 0:
                body = A
                sign = -1.0
            else:
                body = B
                sign = 1.0
                if B >= n:
                    break
            d0 = point[a, 0] - x[body, 0]
            d1 = point[a, 1] - x[body, 1]
            d2 = point[a, 2] - x[body, 2]
            for i in range(3):
                c0 = d1 * F[i, 2] - d2 * F[i, 1]
                c1 = d2 * F[i, 0] - d0 * F[i, 2]
                c2 = d0 * F[i, 1] - d1 * F[i, 0]
                for j in range(3):
                    G[a, s, i, j] = sign * F[i, j]
                    G[a, s, i, 3 + j] = sign * (R[body, 0, j] * c0 + R[body, 1, j] * c1 + R[body, 2, j] * c2)
        if B < n:
            node[a, 1] = B
            mu[a] = mu_bodies
        else:
            k = B - n
            mu[a] = wall_mu[k]
            mode = wall_mode[k]
            if mode == WALL_VELOCITY:
                for i in range(3):
                    vel = F[i, 0] * wall_velocity[k, 0] + F[i, 1] * wall_velocity[k, 1] \
                        + F[i, 2] * wall_velocity[k, 2]
                    w[3 * a + i] = vel
                    w_walls[3 * a + i] = vel
            elif mode == WALL_FORCE:
                node[a, 1] = n + wall_dof[k]
                for i in range(3):
                    G[a, 1, i, 0] = F[i, 0] * wall_normal[k, 0] + F[i, 1] * wall_normal[k, 1] \
                        + F[i, 2] * wall_normal[k, 2]
    return node, G, w, w_walls, mu


@njit
def _jacobian_nnz(node, n):
    """Stored entries of J: 6 per body slot, 1 per force-wall slot."""
    nnz = 0
    for a in range(node.shape[0]):
        for s in range(2):
            k = node[a, s]
            if k >= n:
                nnz += 3
            elif k >= 0:
                nnz += 18
    return nnz


@njit
def _jacobian_fill(node, G, n, indptr, indices, data):
    """J = H^T as CSR (rows 3a + i; columns sorted: body A, body B or the wall's dof)."""
    pos = 0
    indptr[0] = 0
    for a in range(node.shape[0]):
        for i in range(3):
            for s in range(2):
                k = node[a, s]
                if k >= n:
                    indices[pos] = 6 * n + (k - n)
                    data[pos] = G[a, s, i, 0]
                    pos += 1
                elif k >= 0:
                    for j in range(6):
                        indices[pos] = 6 * k + j
                        data[pos] = G[a, s, i, j]
                        pos += 1
            indptr[3 * a + i + 1] = pos


@njit
def _relative_velocity(node, G, n, v, w, out):
    """out = J v + w (3m,) for generalized velocities v (ndof,)."""
    for a in range(node.shape[0]):
        for i in range(3):
            acc = 0.0
            for s in range(2):
                k = node[a, s]
                if k >= n:
                    acc += G[a, s, i, 0] * v[6 * n + (k - n)]
                elif k >= 0:
                    for j in range(6):
                        acc += G[a, s, i, j] * v[6 * k + j]
            out[3 * a + i] = acc + w[3 * a + i]


@njit
def _impulse_velocity(node, G, n, inv_mass, inv_inertia, fw_inv_mass, r, v0, out):
    """out = v0 + M^-1 J^T r (ndof,), summed in the order of scipy's ``Minv @ (J.T @ r)``."""
    ndof = v0.shape[0]
    acc = np.zeros(ndof)
    for a in range(node.shape[0]):
        for i in range(3):
            ri = r[3 * a + i]
            for s in range(2):
                k = node[a, s]
                if k >= n:
                    acc[6 * n + (k - n)] += G[a, s, i, 0] * ri
                elif k >= 0:
                    for j in range(6):
                        acc[6 * k + j] += G[a, s, i, j] * ri
    nb = inv_mass.shape[0]
    for b in range(nb):
        for j in range(3):
            out[6 * b + j] = v0[6 * b + j] + inv_mass[b] * acc[6 * b + j]
        for i in range(3):
            out[6 * b + 3 + i] = v0[6 * b + 3 + i] + (inv_inertia[b, i, 0] * acc[6 * b + 3]
                                                      + inv_inertia[b, i, 1] * acc[6 * b + 4]
                                                      + inv_inertia[b, i, 2] * acc[6 * b + 5])
    for j in range(fw_inv_mass.shape[0]):
        out[6 * nb + j] = v0[6 * nb + j] + fw_inv_mass[j] * acc[6 * nb + j]


@njit
def _free_velocity(v, R, omega, mass, inertia, inv_inertia, gravity, fw_speed, fw_force, fw_mass, dt, gyro):
    """Generalized velocity V0, external forces f, gyroscopic torques fg and v_free = V0 + h M^-1 (f + fg).

    Parameters
    ----------
    v, omega : (n, 3)
        Centroid and WORLD angular velocities.
    R : (n, 3, 3)
    mass : (n,), inertia, inv_inertia : (n, 3, 3) body frame
    gravity : (3,)
    fw_speed, fw_force, fw_mass : (nf,)
        The force-driven walls' speeds along their normals (m/s), forces (N) and masses (kg).
    dt : float
    gyro : bool
    """
    n = mass.shape[0]
    nf = fw_speed.shape[0]
    ndof = 6 * n + nf
    V0 = np.zeros(ndof)
    f = np.zeros(ndof)
    fg = np.zeros(ndof)
    vf = np.empty(ndof)
    Om = np.empty(3)
    IOm = np.empty(3)
    for b in range(n):
        o = 6 * b
        for i in range(3):
            V0[o + i] = v[b, i]
            Om[i] = R[b, 0, i] * omega[b, 0] + R[b, 1, i] * omega[b, 1] + R[b, 2, i] * omega[b, 2]
            V0[o + 3 + i] = Om[i]
            f[o + i] = mass[b] * gravity[i]
        if gyro:
            for i in range(3):
                IOm[i] = inertia[b, i, 0] * Om[0] + inertia[b, i, 1] * Om[1] + inertia[b, i, 2] * Om[2]
            fg[o + 3] = -(Om[1] * IOm[2] - Om[2] * IOm[1])
            fg[o + 4] = -(Om[2] * IOm[0] - Om[0] * IOm[2])
            fg[o + 5] = -(Om[0] * IOm[1] - Om[1] * IOm[0])
        im = 1.0 / mass[b]
        for i in range(3):
            vf[o + i] = V0[o + i] + dt * (im * (f[o + i] + fg[o + i]))
        for i in range(3):
            t = (inv_inertia[b, i, 0] * (f[o + 3] + fg[o + 3]) + inv_inertia[b, i, 1] * (f[o + 4] + fg[o + 4])
                 + inv_inertia[b, i, 2] * (f[o + 5] + fg[o + 5]))
            vf[o + 3 + i] = V0[o + 3 + i] + dt * t
    for j in range(nf):
        d = 6 * n + j
        V0[d] = fw_speed[j]
        f[d] = fw_force[j]
        vf[d] = V0[d] + dt * ((1.0 / fw_mass[j]) * f[d])
    return V0, f, fg, vf


@njit
def _minv_jt(node, G, n, inv_mass, inv_inertia, fw_inv_mass):
    """X[a, s, l, :] = Minv(node[a, s]) G[a, s, l, :] (m, 2, 3, 6): the columns of M^-1 J^T, slot by slot.

    Sums in the order of the rows of M^-1 (as scipy's sparse product M^-1 J^T does).
    """
    m = node.shape[0]
    X = np.zeros((m, 2, 3, 6))
    for a in range(m):
        for s in range(2):
            k = node[a, s]
            if k >= n:
                im = fw_inv_mass[k - n]
                for l in range(3):
                    X[a, s, l, 0] = im * G[a, s, l, 0]
            elif k >= 0:
                im = inv_mass[k]
                for l in range(3):
                    for j in range(3):
                        X[a, s, l, j] = im * G[a, s, l, j]
                        X[a, s, l, 3 + j] = (inv_inertia[k, j, 0] * G[a, s, l, 3]
                                             + inv_inertia[k, j, 1] * G[a, s, l, 4]
                                             + inv_inertia[k, j, 2] * G[a, s, l, 5])
    return X


@njit
def _group_by_node(node, n_nodes):
    """Counting sort of the (contact, slot) pairs by node: start (n_nodes + 1,), contact and slot lists."""
    m = node.shape[0]
    start = np.zeros(n_nodes + 1, dtype=np.int64)
    for a in range(m):
        for s in range(2):
            if node[a, s] >= 0:
                start[node[a, s] + 1] += 1
    for k in range(n_nodes):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    ent_c = np.empty(start[n_nodes], dtype=np.int64)
    ent_s = np.empty(start[n_nodes], dtype=np.int64)
    for a in range(m):
        for s in range(2):
            k = node[a, s]
            if k >= 0:
                ent_c[fill[k]] = a
                ent_s[fill[k]] = s
                fill[k] += 1
    return start, ent_c, ent_s


@njit
def _delassus_pattern(node, n_nodes):
    """Block pattern of W: row pointers and the sorted block columns of each row.

    Returns
    -------
    indptr : (m + 1,) int64, indices : (nb,) int64
        Every block of row a (diagonal included), sorted.
    """
    m = node.shape[0]
    start, ent_c, ent_s = _group_by_node(node, n_nodes)
    indptr = np.zeros(m + 1, dtype=np.int64)
    # pass 1: the size of the union of the (at most two) node lists of each row
    for a in range(m):
        k0 = node[a, 0]
        k1 = node[a, 1]
        i0, e0 = start[k0], start[k0 + 1]
        if k1 >= 0:
            i1, e1 = start[k1], start[k1 + 1]
        else:
            i1, e1 = 0, 0
        cnt = 0
        while i0 < e0 or i1 < e1:
            if i1 >= e1 or (i0 < e0 and ent_c[i0] < ent_c[i1]):
                i0 += 1
            elif i0 >= e0 or ent_c[i1] < ent_c[i0]:
                i1 += 1
            else:
                i0 += 1
                i1 += 1
            cnt += 1
        indptr[a + 1] = indptr[a] + cnt
    indices = np.empty(indptr[m], dtype=np.int64)
    # pass 2: the sorted union itself
    for a in range(m):
        k0 = node[a, 0]
        k1 = node[a, 1]
        i0, e0 = start[k0], start[k0 + 1]
        if k1 >= 0:
            i1, e1 = start[k1], start[k1 + 1]
        else:
            i1, e1 = 0, 0
        p = indptr[a]
        while i0 < e0 or i1 < e1:
            if i1 >= e1 or (i0 < e0 and ent_c[i0] < ent_c[i1]):
                indices[p] = ent_c[i0]
                i0 += 1
            elif i0 >= e0 or ent_c[i1] < ent_c[i0]:
                indices[p] = ent_c[i1]
                i1 += 1
            else:
                indices[p] = ent_c[i0]
                i0 += 1
                i1 += 1
            p += 1
    return indptr, indices


@njit
def _delassus_row(a, node, G, X, n, indptr, indices, off_indices, off_data, dblocks, w_indptr, w_indices, w_data):
    """Row a of W (see :func:`_delassus_fill`); touches only row a's slots of the outputs."""
    lo, hi = indptr[a], indptr[a + 1]
    k = hi - lo
    po = lo - a  # every row holds its diagonal block: a off-diagonal blocks in the rows before
    for p in range(lo, hi):
        b = indices[p]
        # the slots of a and b on a common node, in a's slot order (J's column order): at most two pairs
        npair = 0
        s0 = t0 = s1 = t1 = 0
        for s in range(2):
            ks = node[a, s]
            if ks < 0:
                continue
            for t in range(2):
                if node[b, t] == ks:
                    if npair == 0:
                        s0, t0 = s, t
                    else:
                        s1, t1 = s, t
                    npair += 1
        wall0 = node[a, s0] >= n
        wall1 = npair > 1 and node[a, s1] >= n
        col = p - lo
        for i in range(3):
            base = 9 * lo + 3 * k * i + 3 * col
            for l in range(3):
                acc = 0.0
                if wall0:  # a force-driven wall: one column
                    acc += G[a, s0, i, 0] * X[b, t0, l, 0]
                else:
                    for j in range(6):
                        acc += G[a, s0, i, j] * X[b, t0, l, j]
                if npair > 1:
                    if wall1:
                        acc += G[a, s1, i, 0] * X[b, t1, l, 0]
                    else:
                        for j in range(6):
                            acc += G[a, s1, i, j] * X[b, t1, l, j]
                if b == a:
                    dblocks[a, i, l] = acc
                else:
                    off_data[po, i, l] = acc
                w_indices[base + l] = 3 * b + l
                w_data[base + l] = acc
        if b != a:
            off_indices[po] = b
            po += 1
    for i in range(3):
        w_indptr[3 * a + i + 1] = 9 * lo + 3 * k * (i + 1)


@njit
def _delassus_fill(node, G, X, n, indptr, indices, off_indptr, off_indices, off_data, dblocks, w_indptr, w_indices,
                   w_data):
    """W's blocks on the pattern (indptr, indices), written as NSGS's split form and as a scalar CSR.

    W_ab[i, l] = sum over the slots s of a (in J's column order) on a node shared with
    slot t of b, of sum_j G[a, s, i, j] X[b, t, l, j]: the order in which scipy's
    product J (M^-1 J^T) sums, so that both backends give the same W.

    Parameters
    ----------
    node, G : see :func:`_contact_blocks`
    X : see :func:`_minv_jt`
    n : int
    indptr, indices : the block pattern (:func:`_delassus_pattern`), every row with its diagonal block
    off_indptr (m + 1,), off_indices (nb - m,), off_data (nb - m, 3, 3), dblocks (m, 3, 3) : out
        Off-diagonal blocks in block CSR, and the diagonal blocks.
    w_indptr (3m + 1,), w_indices (9 nb,), w_data (9 nb,) : out
        W as a scalar CSR (sorted columns, full 3x3 blocks).
    """
    m = node.shape[0]
    off_indptr[0] = 0
    w_indptr[0] = 0
    for a in range(m):
        off_indptr[a + 1] = indptr[a + 1] - (a + 1)
        _delassus_row(a, node, G, X, n, indptr, indices, off_indices, off_data, dblocks, w_indptr, w_indices, w_data)


@njit(parallel=True)
def _delassus_fill_parallel(node, G, X, n, indptr, indices, off_indptr, off_indices, off_data, dblocks, w_indptr,
                            w_indices, w_data):
    """:func:`_delassus_fill` with the rows shared among threads (rows are independent: same output, bit for bit)."""
    m = node.shape[0]
    off_indptr[0] = 0
    w_indptr[0] = 0
    for a in prange(m):
        off_indptr[a + 1] = indptr[a + 1] - (a + 1)
        _delassus_row(a, node, G, X, n, indptr, indices, off_indices, off_data, dblocks, w_indptr, w_indices, w_data)
