"""Numba kernels of the local problem (private; plain arrays in, plain arrays out).

W's block views (:attr:`lcpgrain.problem.ContactProblem.blocks` and
:attr:`~lcpgrain.problem.ContactProblem.split_blocks`) from one another or from W's CSR
arrays, and W = J M^-1 J^T assembled from its factors (:class:`lcpgrain.problem.BodyForm`).

Representation of a contact a in the factors (the "slots"): at most two nodes carry
mass behind a contact; ``node[a, s]`` is the node of slot s (-1: none), ``G[a, s]``
(3 x 6) the block of J of contact a on the dofs of that node, and
``X[b, t, l, :] = Minv(node) G[b, t, l, :]`` (row 3b + l of J restricted to the node of
slot t, times the node's inverse mass: a column of M^-1 J^T), so that

    W_ab[i, l] = sum over the slots s of a and t of b with node[a, s] == node[b, t]
                 of G[a, s, i, :] . X[b, t, l, :].

Nodes >= ``n`` are one-dof walls: only the first column of their blocks is read.
Contacts are grouped by node with a counting sort, in increasing contact order, so
the block columns of row a are the sorted union of (at most) two sorted lists. Each
block is computed on its own, summed in the order of scipy's sparse product
J (M^-1 J^T).
"""
from __future__ import annotations

import numpy as np
from numba import prange

from lcpgrain._fixed import spd_inverse
from lcpgrain._numba import njit

#: W's block count from which :func:`_delassus_fill_parallel` is used (below it, starting the
#: threads costs more than they save)
PARALLEL_BLOCKS = 100_000


@njit
def _blocks_from_split(off_indptr, off_indices, off_data, dblocks, has):
    """(indptr, indices, data, diag) of :class:`BlockStructure` from the split view.

    The split view is W's sorted block rows without their diagonal blocks
    (``off_*``), the diagonal blocks ``dblocks`` (m, 3, 3) and ``has`` (m,) bool
    (the diagonal block is stored); each present diagonal block goes back at its
    sorted place in its row.
    """
    m = dblocks.shape[0]
    indptr = np.zeros(m + 1, dtype=np.int64)
    for a in range(m):
        indptr[a + 1] = indptr[a] + (off_indptr[a + 1] - off_indptr[a]) + (1 if has[a] else 0)
    nb = indptr[m]
    indices = np.empty(nb, dtype=np.int64)
    data = np.empty((nb, 3, 3))
    diag = np.full(m, -1, dtype=np.int64)
    for a in range(m):
        k = indptr[a]
        placed = not has[a]
        for j in range(off_indptr[a], off_indptr[a + 1]):
            b = off_indices[j]
            if not placed and b > a:
                indices[k] = a
                data[k] = dblocks[a]
                diag[a] = k
                k += 1
                placed = True
            indices[k] = b
            data[k] = off_data[j]
            k += 1
        if not placed:
            indices[k] = a
            data[k] = dblocks[a]
            diag[a] = k
    return indptr, indices, data, diag


@njit
def _csr_blocks(indptr, indices, data, m):
    """(indptr, indices, data, diag) of :class:`BlockStructure` from W's CSR arrays (3m x 3m,
    column indices sorted in each row).

    A block exists where W stores an entry (a stored zero included), blocks sorted by
    column in each block row and their entries summed into zeros: the blocks of
    scipy's BSR conversion of W (``tobsr`` then ``sort_indices``), in one pass over
    the non-zeros (the block columns of a block row merge its three sorted rows).
    """
    bptr = np.zeros(m + 1, dtype=np.int64)
    bcols = np.empty(max(indptr[3 * m] - indptr[0], 1), dtype=np.int64)
    nb = 0
    for a in range(m):
        p0 = indptr[3 * a]
        p1 = indptr[3 * a + 1]
        p2 = indptr[3 * a + 2]
        e0 = p1
        e1 = p2
        e2 = indptr[3 * a + 3]
        last = -1
        while p0 < e0 or p1 < e1 or p2 < e2:
            b = -1
            if p0 < e0:
                b = indices[p0] // 3
            if p1 < e1 and (b < 0 or indices[p1] // 3 < b):
                b = indices[p1] // 3
            if p2 < e2 and (b < 0 or indices[p2] // 3 < b):
                b = indices[p2] // 3
            if b != last:
                bcols[nb] = b
                nb += 1
                last = b
            while p0 < e0 and indices[p0] // 3 == b:
                p0 += 1
            while p1 < e1 and indices[p1] // 3 == b:
                p1 += 1
            while p2 < e2 and indices[p2] // 3 == b:
                p2 += 1
        bptr[a + 1] = nb
    bind = np.empty(nb, dtype=np.int64)
    for k in range(nb):
        bind[k] = bcols[k]
    bdata = np.zeros((nb, 3, 3))
    diag = np.full(m, -1, dtype=np.int64)
    for a in range(m):
        for i in range(3 * a, 3 * a + 3):
            k = bptr[a]
            for p in range(indptr[i], indptr[i + 1]):
                j = indices[p]
                b = j // 3
                while bind[k] != b:
                    k += 1
                bdata[k, i - 3 * a, j - 3 * b] += data[p]
        for k in range(bptr[a], bptr[a + 1]):
            if bind[k] == a:
                diag[a] = k
    return bptr, bind, bdata, diag


@njit
def _split_of_blocks(indptr, indices, data, diag):
    """:attr:`ContactProblem.split_blocks` from the block-CSR form: the off-diagonal blocks
    (indptr, indices, data), the diagonal blocks (m, 3, 3) and the mask of present ones."""
    m = indptr.shape[0] - 1
    off_ptr = np.zeros(m + 1, dtype=np.int64)
    for a in range(m):
        off_ptr[a + 1] = off_ptr[a] + (indptr[a + 1] - indptr[a]) - (1 if diag[a] >= 0 else 0)
    off_ind = np.empty(off_ptr[m], dtype=np.int64)
    off_data = np.empty((off_ptr[m], 3, 3))
    dblocks = np.zeros((m, 3, 3))
    has = np.zeros(m, dtype=np.bool_)
    k = 0
    for a in range(m):
        for p in range(indptr[a], indptr[a + 1]):
            if indices[p] == a:
                has[a] = True
                for i in range(3):
                    for j in range(3):
                        dblocks[a, i, j] = data[p, i, j]
            else:
                off_ind[k] = indices[p]
                for i in range(3):
                    for j in range(3):
                        off_data[k, i, j] = data[p, i, j]
                k += 1
    return off_ptr, off_ind, off_data, dblocks, has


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
    node : (m, 2) int64, G, X : (m, 2, 3, 6) float64
        The slots (module docstring).
    n : int
        Nodes >= n are one-dof walls (only column 0 of their blocks is read).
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


@njit
def _node_masses(minv, out):
    """out[k] = the inverse of minv[k] (6, 6) on its used dofs, 1 on the others (a dof is unused
    when its row and column of minv are zero, as a one-dof wall's five padding dofs).

    Returns the first node whose used block is not positive definite, or -1.
    """
    n = minv.shape[0]
    for k in range(n):
        use = np.zeros(6, dtype=np.bool_)
        nu = 0
        for i in range(6):
            for j in range(6):
                if minv[k, i, j] != 0.0:
                    use[i] = True
            if use[i]:
                nu += 1
        idx = np.empty(nu, dtype=np.int64)
        c = 0
        for i in range(6):
            if use[i]:
                idx[c] = i
                c += 1
        B = np.empty((nu, nu))
        for a in range(nu):
            for b in range(nu):
                B[a, b] = minv[k, idx[a], idx[b]]
        Bi, ok = spd_inverse(B)
        if not ok:
            return k
        for i in range(6):
            for j in range(6):
                out[k, i, j] = 0.0
            if not use[i]:
                out[k, i, i] = 1.0
        for a in range(nu):
            for b in range(nu):
                out[k, idx[a], idx[b]] = Bi[a, b]
    return -1
