"""The condensed fragments as rigid clusters: the condensed problem assembled in the body form."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from lcpgrain import _fixed
from lcpgrain._numba import njit
from lcpgrain.problem import BodyForm, ContactProblem, rigid_node_minv
from lcpgrain.solvers.condensed._coarse import outside
from lcpgrain.solvers.condensed._fragments import dofs
from lcpgrain.solvers.condensed._merge import Merge, body_duplicate_pairs, duplicate_groups


@njit
def _cluster_slots(node, G, X, Ec, new, clus, d, R, minv, Iinv, out_node, out_G, out_X):
    """The slots of the contacts Ec in the clusters' dofs (see :meth:`_Clusters.slots`).

    new[b]: the node of body/wall b in the condensed problem; clus[b]: b's cluster or
    -1; d[b] = x_b - x_cluster; R[b]: b's rotation; minv, Iinv: each cluster's 1/mass
    and inverse world inertia. A cluster's slot: G' = G T_b, with
    T_b (v_c, w_c) = (v_c + w_c x d_b, R_b^T w_c), so G'_rot = R_b G_rot + d_b x G_lin,
    and X' = M_c^-1 G'^T. Two slots on one node are summed into the first.
    """
    for j in range(Ec.shape[0]):
        a = Ec[j]
        for s in range(2):
            b = node[a, s]
            if b < 0:
                out_node[j, s] = -1
                continue
            out_node[j, s] = new[b]
            c = clus[b]
            if c < 0:
                for l in range(3):
                    for k in range(6):
                        out_G[j, s, l, k] = G[a, s, l, k]
                        out_X[j, s, l, k] = X[a, s, l, k]
                continue
            for l in range(3):
                g0 = G[a, s, l, 0]
                g1 = G[a, s, l, 1]
                g2 = G[a, s, l, 2]
                h0 = G[a, s, l, 3]
                h1 = G[a, s, l, 4]
                h2 = G[a, s, l, 5]
                w0 = R[b, 0, 0] * h0 + R[b, 0, 1] * h1 + R[b, 0, 2] * h2 + d[b, 1] * g2 - d[b, 2] * g1
                w1 = R[b, 1, 0] * h0 + R[b, 1, 1] * h1 + R[b, 1, 2] * h2 + d[b, 2] * g0 - d[b, 0] * g2
                w2 = R[b, 2, 0] * h0 + R[b, 2, 1] * h1 + R[b, 2, 2] * h2 + d[b, 0] * g1 - d[b, 1] * g0
                out_G[j, s, l, 0] = g0
                out_G[j, s, l, 1] = g1
                out_G[j, s, l, 2] = g2
                out_X[j, s, l, 0] = minv[c] * g0
                out_X[j, s, l, 1] = minv[c] * g1
                out_X[j, s, l, 2] = minv[c] * g2
                out_G[j, s, l, 3] = w0
                out_G[j, s, l, 4] = w1
                out_G[j, s, l, 5] = w2
                for i in range(3):
                    out_X[j, s, l, 3 + i] = Iinv[c, i, 0] * w0 + Iinv[c, i, 1] * w1 + Iinv[c, i, 2] * w2
        if out_node[j, 0] >= 0 and out_node[j, 0] == out_node[j, 1]:
            for l in range(3):
                for k in range(6):
                    out_G[j, 0, l, k] += out_G[j, 1, l, k]
                    out_X[j, 0, l, k] += out_X[j, 1, l, k]
                    out_G[j, 1, l, k] = 0.0
                    out_X[j, 1, l, k] = 0.0
            out_node[j, 1] = -1


class _Clusters:
    """The condensed fragments as rigid clusters (see :func:`rigid_clusters`)."""

    __slots__ = ("form", "clus", "d", "minv", "Iinv", "nc")

    def __init__(self, form, clus, d, minv, Iinv, nc):
        self.form, self.clus, self.d, self.minv, self.Iinv, self.nc = form, clus, d, minv, Iinv, nc

    def slots(self, Ec: np.ndarray):
        """The :class:`BodyForm` of the contacts Ec in the clusters' dofs (nodes: the clusters,
        then the other nodes Ec touches, in their order)."""
        form = self.form
        nn = self.clus.size
        used = np.unique(form.node[Ec])
        used = used[used >= 0]
        free = used[self.clus[used] < 0]
        new = np.full(nn, -1, dtype=np.int64)
        inb = self.clus >= 0
        new[inb] = self.clus[inb]
        new[free] = self.nc + np.arange(free.size)
        k = Ec.size
        out_node = np.empty((k, 2), dtype=np.int64)
        out_G = np.zeros((k, 2, 3, 6))
        out_X = np.zeros((k, 2, 3, 6))
        _cluster_slots(form.node, form.G, form.X, np.ascontiguousarray(Ec, dtype=np.int64), new, self.clus, self.d,
                       form.rigid[1], self.minv, self.Iinv, out_node, out_G, out_X)
        # the clusters' (world-frame inertia), then the free nodes' own
        nodes_minv = (None if form.minv is None else
                      np.concatenate([rigid_node_minv(self.minv, self.Iinv), form.minv[free]]))
        return BodyForm(out_node, out_G, out_X, minv=nodes_minv)


def form_matches(problem: ContactProblem) -> bool:
    """Whether the problem's body form has W's diagonal blocks (relative 1e-8 of each block's largest entry)."""
    form = problem.body_form
    if form is None or form.rigid is None:
        return False
    db = problem.split_blocks[3]
    scale = np.abs(db).reshape(-1, 9).max(axis=1)
    return bool(np.all(np.abs(form.diagonal() - db).reshape(-1, 9).max(axis=1) <= 1e-8 * scale))


def rigid_groups(node: np.ndarray, groups: list) -> list:
    """The fragments split at their partly broken faces: rigid pieces for the clusters.

    A bond face holds its two tetrahedra together rigidly while it keeps its 3
    points (3 non-collinear points fix the relative motion); with 1 or 2 left it is
    a hinge, and a grain with such a face is no rigid body (rank of W_FF 6 n - 7 or
    less). Here each group is split into the pieces its full faces (3 or more points
    between a pair of tetrahedra) hold together; the points of a partly broken face
    stay in their piece when both tetrahedra are in it (the grain is still rigid),
    else (a hinge between two pieces) they are left to the condensed problem as
    cohesive contacts (why not release the grain whole: docs/tuning.md).
    """
    out = []
    for F in groups:
        pairs = node[F]
        key = pairs[:, 0] * (int(node.max()) + 2) + (pairs[:, 1] + 1)
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        full = cnt[inv] >= 3
        if full.all():
            out.append(F)
            continue
        # pieces: the tetrahedra held together by full faces; a point of a partly broken
        # face stays with its piece when both its tetrahedra are in it (still rigid), else
        # it is left out (a hinge between two pieces)
        tets, loc = np.unique(pairs, return_inverse=True)
        loc = loc.reshape(-1, 2)
        A = sp.csr_matrix((np.ones(int(full.sum())), (loc[full, 0], loc[full, 1])), shape=(tets.size, tets.size))
        _, lab = connected_components(A, directed=False)
        keep = lab[loc[:, 0]] == lab[loc[:, 1]]
        piece = lab[loc[:, 0]]
        for k in np.unique(piece[keep]):
            out.append(F[keep & (piece == k)])
    return out


def rigid_clusters(form, frs, condensed):
    """(clusters, non-rigid): each condensed fragment as one rigid cluster (mass, centroid,
    world inertia about it), and the condensed fragments left out because their bonds do
    not hold them rigid (rank of W_FF < 6 n - 6: a hinge, as partial breakage leaves);
    the caller releases those.

    (None, []) when ``form`` is None or has no placement, or a fragment's bodies are
    not bodies of the form (or belong to two fragments); the condensed problem is then
    built from S's rows (:func:`coarse_problem`).
    """
    if form is None or form.rigid is None:
        return None, []
    x, R, mass, inertia = form.rigid
    n = x.shape[0]
    nn = max(form.n_nodes, n)
    clus = np.full(nn, -1, dtype=np.int64)
    nc = 0
    bad = []
    for i, (fr, on) in enumerate(zip(frs, condensed)):
        if not on or fr is None:
            continue
        nodes = np.unique(form.node[fr.F])
        if nodes[0] < 0 or nodes[-1] >= n or np.any(clus[nodes] >= 0):
            return None, []
        if fr.rank != 6 * nodes.size - 6:
            bad.append(i)
            continue
        clus[nodes] = nc
        nc += 1
    inb = clus[:n] >= 0
    cb = clus[:n][inb]
    bodies = np.flatnonzero(inb)
    M = np.bincount(cb, weights=mass[bodies], minlength=nc).astype(np.float64)
    xc = np.stack([np.bincount(cb, weights=mass[bodies] * x[bodies, i], minlength=nc) for i in range(3)],
                  axis=1).astype(np.float64)
    xc /= np.where(M > 0, M, 1.0)[:, None]
    d = np.zeros((n, 3))
    d[bodies] = x[bodies] - xc[cb]
    Rb = R[bodies]
    Iw = np.einsum("bij,bjk,blk->bil", Rb, inertia[bodies], Rb)
    db = d[bodies]
    Iw += mass[bodies, None, None] * (np.einsum("bi,bi->b", db, db)[:, None, None] * np.eye(3)
                                      - db[:, :, None] * db[:, None, :])
    Ic = np.zeros((nc, 3, 3))
    np.add.at(Ic, cb, Iw)
    return _Clusters(form, clus, d, 1.0 / M, np.ascontiguousarray(_fixed.inv3(Ic)), nc), bad


def coarse_from_clusters(problem: ContactProblem, frs: list, condensed: np.ndarray, cl: _Clusters,
                          q_rel: float | None = None):
    """:func:`coarse_problem` with the rigid clusters' W: (E, coarse ContactProblem, internal, merge).

    W_EE - sum_F C_F^T C_F is, exactly, the Delassus operator of the contacts E on
    the rigid clusters (module docstring, step 3): it is assembled here from the
    clusters' body form (:meth:`_Clusters.slots`), which the problem then carries;
    only q_c = q_E - sum_F C_F^T g_F comes from the fragments' factors. ``internal``:
    the contacts of E whose two bodies are in one cluster (topology, not round-off).
    With ``q_rel`` the duplicates are merged first (:func:`merge_duplicates`' test,
    on the factors: :func:`body_duplicate_pairs`) and only the merged problem is
    assembled: ``coarse`` is then ``merge.problem`` (merge None when nothing merges).
    """
    m = problem.m
    E = outside(m, frs, condensed)
    nE = E.size
    if nE == 0:
        return E, None, np.zeros(0, dtype=bool), None
    node = cl.form.node[E]
    ca = np.where(node >= 0, cl.clus[np.maximum(node, 0)], -1)
    internal = (ca[:, 0] >= 0) & (ca[:, 0] == ca[:, 1])
    posE = np.full(m, -1, dtype=np.int64)
    posE[E] = np.arange(nE)
    qc = problem.q[dofs(E)].copy()
    for fr, on in zip(frs, condensed):
        if on and fr.E.size:
            qc[dofs(posE[fr.E])] -= fr.coupled_q()
    bf = cl.slots(E)
    mu = problem.mu[E]
    c = problem.c[E]
    ids = None if problem.ids is None else problem.ids[E]
    cohesion = None if problem.cohesion is None else c
    merge = None
    if q_rel is not None and not internal.any():
        a, b = body_duplicate_pairs(bf.node, bf.G, bf.X, mu, c, qc, q_rel * _fixed.norm(qc))
        if a.size:
            group, count, reps = duplicate_groups(a, b, nE)
            merged = bf.take(reps).to_problem(qc[dofs(reps)], mu[reps], None if cohesion is None else cohesion[reps],
                                              None if ids is None else ids[reps], source=problem.source)
            merge = Merge(merged, group, count)
            return E, merged, internal, merge
    return E, bf.to_problem(qc, mu, cohesion, ids, source=problem.source), internal, merge
