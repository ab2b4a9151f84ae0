"""The contact problem of one NSCD time step, as a public, checkable object.

Two forms, as in FCLIB (Acary, Brémond, Huber 2014) and Siconos:

Local form (:class:`ContactProblem`), contacts a = 1..m, unknowns ordered per
contact as (n, t1, t2)::

    u = W r + q,        W = H^T M^-1 H   (3m x 3m, sparse 3x3 blocks)
    r_a + c_a e_n in K_mu_a,  u_hat_a in K_mu_a*,  (r_a + c_a e_n) . u_hat_a = 0
    u_hat_a = u_a + mu_a ||u_t,a|| e_n          (De Saxcé's modified velocity)

Global form (:class:`GlobalContactProblem`), n degrees of freedom::

    M v = f + H r,      u = H^T v + w

which condenses to the local form with W = H^T M^-1 H, q = H^T M^-1 f + w,
computed here without a dense inverse of M.

Units: r is an impulse (N s), u a velocity (m/s), W in m/(N s^2)... i.e. 1/kg,
q in m/s, cohesion c an impulse (N s): c = C_n S h for a bond of strength C_n (Pa)
carrying the area S (m^2) over the step h (s).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from lcpgrain._fixed import spd_inverse
from lcpgrain._numba import njit

__all__ = ["ProblemError", "ContactProblem", "GlobalContactProblem", "BlockStructure", "BodyForm"]


class ProblemError(ValueError):
    """A contact problem is malformed; the message names the field and the value."""


def _vector(name: str, x, size: int | None = None, *, source: str = "") -> np.ndarray:
    where = f"{source}: " if source else ""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{where}field '{name}' is not numeric: {exc}") from None
    a = np.ascontiguousarray(a.reshape(-1)) if a.ndim <= 1 else a
    if a.ndim != 1:
        raise ProblemError(f"{where}field '{name}' must be a vector, got shape {a.shape}")
    if size is not None and a.size != size:
        raise ProblemError(f"{where}field '{name}' has {a.size} entries, expected {size}")
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ProblemError(f"{where}field '{name}' has a non-finite value {a[i]} at index {i}")
    return a


def _matrix(name: str, A, shape: tuple[int, int] | None = None, *, source: str = "") -> sp.csr_matrix:
    where = f"{source}: " if source else ""
    if not sp.issparse(A):
        try:
            A = np.asarray(A, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"{where}field '{name}' is not numeric: {exc}") from None
        if A.ndim != 2:
            raise ProblemError(f"{where}field '{name}' must be a matrix, got shape {A.shape}")
    A = sp.csr_matrix(A, dtype=np.float64)
    A.sum_duplicates()
    A.sort_indices()
    if shape is not None and A.shape != shape:
        raise ProblemError(f"{where}field '{name}' has shape {A.shape}, expected {shape}")
    if A.nnz and not np.all(np.isfinite(A.data)):
        raise ProblemError(f"{where}field '{name}' has non-finite entries")
    return A


def _ids(x, source: str) -> np.ndarray:
    """Contact identities as int64, refusing what would be silently truncated (1.5, nan, strings)."""
    where = f"{source}: " if source else ""
    a = np.asarray(x)
    if a.dtype.kind in "iub":
        return a.astype(np.int64).reshape(-1)
    if a.dtype.kind == "f":
        bad = ~(np.isfinite(a) & (a == np.round(a)) & (np.abs(a) < 2.0 ** 63))
        if bad.any():
            i = int(np.flatnonzero(bad.reshape(-1))[0])
            raise ProblemError(f"{where}field 'ids' has a non-integer value {a.reshape(-1)[i]} at index {i}")
        return a.astype(np.int64).reshape(-1)
    raise ProblemError(f"{where}field 'ids' must hold integers, got dtype {a.dtype}")


def _check_mu_c(mu, cohesion, m: int, source: str):
    mu = _vector("mu", mu, m, source=source)
    if (mu < 0).any():
        i = int(np.flatnonzero(mu < 0)[0])
        raise ProblemError(f"{source + ': ' if source else ''}field 'mu' is negative ({mu[i]}) at contact {i}")
    if cohesion is not None:
        cohesion = _vector("cohesion", cohesion, m, source=source)
        if (cohesion < 0).any():
            i = int(np.flatnonzero(cohesion < 0)[0])
            raise ProblemError(
                f"{source + ': ' if source else ''}field 'cohesion' is negative ({cohesion[i]}) at contact {i}")
        if not cohesion.any():
            cohesion = None  # leave out what the problem does not need
    return mu, cohesion


@dataclass(frozen=True)
class BlockStructure:
    """W in block-CSR form (3x3 blocks), the layout the NSGS kernels sweep.

    Attributes
    ----------
    indptr : (m+1,) int64
        Row pointers over blocks.
    indices : (nb,) int64
        Block column of each stored block.
    data : (nb, 3, 3) float64
        The blocks W_ab.
    diag : (m,) int64
        Position in ``indices`` of each diagonal block W_aa (-1 if absent).
    """

    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    diag: np.ndarray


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


class BodyForm:
    """W = J M^-1 J^T kept factored, contact by contact (two slots each): the body form.

    Each contact a couples at most two nodes (a body's 6 dofs, or a force-driven
    wall's one, padded to 6). Its relative velocity is
    u_a = q_a + sum_s G[a, s] v[node[a, s]], where v = M^-1 J^T r is the velocity the
    reactions give the nodes; hence W_ab = sum over shared nodes of G_a,s X_b,s'^T.
    A Gauss-Seidel sweep in this form (LMGC90's, Jean 1999) costs O(1) per contact
    whatever the coordination (a loaded plate touches hundreds of contacts, which W's
    explicit rows then all carry).

    Parameters
    ----------
    node : (m, 2) int64
        The node of each slot, -1 for none (a fixed or velocity-driven wall).
    G : (m, 2, 3, 6) float64
        J's block of each slot, rows (n, t1, t2): m/s per node velocity unit.
    X : (m, 2, 3, 6) float64
        The matching block of M^-1 J^T: X[a, s, l, :] = M_node^-1 G[a, s, l, :], 1/kg.
    rigid : (x, R, mass, inertia) or None
        When nodes 0..n-1 are rigid bodies with the engine's dofs (centroid velocity,
        world frame; angular velocity, body frame; :mod:`lcpgrain.dynamics.assembly`):
        their centroids x (n, 3) m, rotations R (n, 3, 3), masses (n,) kg and body-frame
        inertias (n, 3, 3) kg m^2. Nodes >= n are one-dof walls. The condensation uses
        it to write its rigid clusters in this form.

    Notes
    -----
    A problem carries it (``problem.body_form``) when its builder knows it: the
    engine's assembly and the rigid-fragment condensation
    (:mod:`lcpgrain.solvers.condensed`). W itself stays the problem's definition (the
    error is measured with it); :meth:`delassus` rebuilds it from the factors, which
    the tests compare with W.

    References
    ----------
    Jean M. (1999) The non-smooth contact dynamics method, Comput. Methods Appl.
    Mech. Engrg. 177, 235-257 (NLGS on the body velocities).
    """

    __slots__ = ("node", "G", "X", "rigid")

    def __init__(self, node, G, X, rigid=None):
        node = np.ascontiguousarray(node, dtype=np.int64)
        G = np.ascontiguousarray(G, dtype=np.float64)
        X = np.ascontiguousarray(X, dtype=np.float64)
        m = node.shape[0] if node.ndim == 2 else -1
        if node.ndim != 2 or node.shape[1] != 2:
            raise ProblemError(f"body form: node must be (m, 2), got shape {node.shape}")
        for name, A in (("G", G), ("X", X)):
            if A.shape != (m, 2, 3, 6):
                raise ProblemError(f"body form: {name} must be ({m}, 2, 3, 6), got shape {A.shape}")
            if not np.isfinite(A).all():
                raise ProblemError(f"body form: {name} has non-finite entries")
        if m and node.min() < -1:
            raise ProblemError(f"body form: node has entries below -1 (min {node.min()})")
        if rigid is not None:
            x, R, mass, inertia = (np.ascontiguousarray(a, dtype=np.float64) for a in rigid)
            n = x.shape[0]
            if x.shape != (n, 3) or R.shape != (n, 3, 3) or mass.shape != (n,) or inertia.shape != (n, 3, 3):
                raise ProblemError(f"body form: rigid must be x (n, 3), R (n, 3, 3), mass (n,), inertia (n, 3, 3), "
                                   f"got {x.shape}, {R.shape}, {mass.shape}, {inertia.shape}")
            rigid = (x, R, mass, inertia)
        self.node, self.G, self.X, self.rigid = node, G, X, rigid

    @property
    def m(self) -> int:
        """Number of contacts."""
        return self.node.shape[0]

    @property
    def n_nodes(self) -> int:
        """Number of nodes (1 + the largest node index)."""
        return int(self.node.max()) + 1 if self.node.size else 0

    def diagonal(self) -> np.ndarray:
        """(m, 3, 3) W_aa = sum_s G[a, s] X[a, s]^T, 1/kg."""
        on = (self.node >= 0)[:, :, None, None]
        return np.einsum("asij,askj->aik", self.G * on, self.X)

    def delassus(self) -> sp.csr_matrix:
        """W = J M^-1 J^T rebuilt from the factors (3m, 3m), 1/kg (for checks)."""
        m, nn = self.m, self.n_nodes
        rows, cols, J, Y = [], [], [], []
        for s in range(2):
            on = np.flatnonzero(self.node[:, s] >= 0)
            r = (3 * on[:, None] + np.arange(3)[None, :]).reshape(-1)
            c = (6 * self.node[on, s][:, None] + np.arange(6)[None, :])
            rows.append(np.repeat(r, 6))
            cols.append(np.repeat(c, 3, axis=0).reshape(-1))
            J.append(self.G[on, s].reshape(-1))
            Y.append(self.X[on, s].reshape(-1))
        rr, cc = np.concatenate(rows), np.concatenate(cols)
        Jm = sp.csr_matrix((np.concatenate(J), (rr, cc)), shape=(3 * m, 6 * nn))
        Xm = sp.csr_matrix((np.concatenate(Y), (rr, cc)), shape=(3 * m, 6 * nn))
        return (Jm @ Xm.T).tocsr()

    def take(self, idx: np.ndarray) -> "BodyForm":
        """The contacts ``idx`` only (same nodes)."""
        return BodyForm(self.node[idx], self.G[idx], self.X[idx], self.rigid)


@dataclass(frozen=True, eq=False)
class ContactProblem:
    """Local frictional-contact problem u = W r + q with Coulomb and cohesion.

    Parameters
    ----------
    W : (3m, 3m) sparse or dense array
        Delassus operator, 1/kg. Symmetric positive semi-definite in theory;
        an asymmetric W is accepted and its asymmetry reported.
    q : (3m,) array
        Free relative velocity, m/s, ordered per contact (n, t1, t2).
    mu : (m,) array
        Coulomb friction coefficients, >= 0 (0: frictionless, no tangential work).
    cohesion : (m,) array or None
        Cohesion impulses c_a = C_n S_a h (N s), >= 0; None or all zero when no bonds.
    ids : (m,) int64 array or None
        Optional persistent contact identities (engine keys).
    info : dict
        FCLIB info strings (title, description, math_info).
    source : str
        Where the problem came from (file name), used in error messages.

    Raises
    ------
    ProblemError
        On wrong shapes, non-finite values, negative mu or cohesion.
    """

    W: sp.csr_matrix
    q: np.ndarray
    mu: np.ndarray
    cohesion: np.ndarray | None = None
    ids: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        src = self.source
        q = _vector("q", self.q, source=src)
        if q.size % 3:
            raise ProblemError(f"{src + ': ' if src else ''}field 'q' has {q.size} entries, not a multiple of 3")
        m = q.size // 3
        W = _matrix("W", self.W, (3 * m, 3 * m), source=src)
        mu, c = _check_mu_c(self.mu, self.cohesion, m, src)
        ids = None if self.ids is None else _ids(self.ids, src)
        if ids is not None and ids.size != m:
            raise ProblemError(f"{src + ': ' if src else ''}field 'ids' has {ids.size} entries, expected {m}")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "cohesion", c)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "info", dict(self.info))

    @property
    def m(self) -> int:
        """Number of contacts."""
        return self.q.size // 3

    @property
    def body_form(self) -> BodyForm | None:
        """W's factors (:class:`BodyForm`) when the problem's builder attached them, else None."""
        return self.__dict__.get("_body_form")

    def attach_body_form(self, form: BodyForm) -> None:
        """Attach W's factors (built by the caller from the same J and M as W).

        Raises
        ------
        ProblemError
            When ``form`` is not a BodyForm of this problem's m contacts.
        """
        if not isinstance(form, BodyForm):
            raise ProblemError(f"body form must be a BodyForm, got {type(form).__name__}")
        if form.m != self.m:
            raise ProblemError(f"{self.source + ': ' if self.source else ''}body form has {form.m} contacts, "
                               f"the problem {self.m}")
        self.__dict__["_body_form"] = form
        self.__dict__.pop("_lcpgrain_nsgs_work", None)   # NSGS's work arrays are rebuilt with it

    @property
    def c(self) -> np.ndarray:
        """(m,) cohesion impulses, zeros when the problem has none."""
        return self.cohesion if self.cohesion is not None else np.zeros(self.m)

    @property
    def frictionless(self) -> bool:
        """True when every mu is 0 (a pure LCP on the normal rows)."""
        return not self.mu.any()

    @cached_property
    def asymmetry(self) -> float:
        """||W - W^T||_F / ||W||_F (0 for a symmetric W)."""
        nW = spla.norm(self.W)
        return float(spla.norm(self.W - self.W.T) / nW) if nW > 0 else 0.0

    @cached_property
    def blocks(self) -> BlockStructure:
        """W as 3x3 block-CSR with the diagonal positions (built once).

        From W's CSR arrays in one pass (:func:`_csr_blocks`, the blocks of scipy's BSR
        conversion), or, when the split view (:attr:`split_blocks`) is already there
        (the assembly fills it from its kernels), by merging the diagonal blocks back
        into it (:func:`_blocks_from_split`).
        """
        sb = self.__dict__.get("split_blocks")
        if sb is not None:
            return BlockStructure(*_blocks_from_split(*sb))
        W = self.W if self.W.has_sorted_indices else self.W.sorted_indices()
        return BlockStructure(*_csr_blocks(W.indptr, W.indices, W.data, self.m))

    @cached_property
    def split_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """W split as (indptr, indices, data) of the off-diagonal blocks, the
        diagonal blocks (m, 3, 3) and a (m,) bool mask of present diagonal blocks."""
        B = self.blocks
        return _split_of_blocks(B.indptr, B.indices, B.data, B.diag)

    def velocity(self, r: np.ndarray) -> np.ndarray:
        """u = W r + q for reactions r (3m,)."""
        return self.W @ r + self.q

    def describe(self) -> str:
        """One line: contacts, nnz, mu range, cohesion, asymmetry."""
        nc = 0 if self.cohesion is None else int(np.count_nonzero(self.cohesion))
        return (f"{self.m} contacts, nnz(W) {self.W.nnz}, mu in [{self.mu.min() if self.m else 0:g}, "
                f"{self.mu.max() if self.m else 0:g}], {nc} cohesive, asymmetry {self.asymmetry:.2e}")


def _block_components(M: sp.csr_matrix, max_block: int):
    """Connected components of M's sparsity graph if all have <= max_block dofs."""
    ncomp, labels = connected_components(M, directed=False)
    sizes = np.bincount(labels, minlength=ncomp)
    if sizes.max(initial=0) > max_block:
        return None
    return ncomp, labels


@njit
def _spd_inverse_blocks(B):
    """Inverses of symmetric positive definite blocks B (nb, k, k) in a fixed order of operations.

    1 x 1 blocks are inverted as 1 / b; larger ones by Cholesky (:func:`lcpgrain._fixed.spd_inverse`,
    not LAPACK: the same bits on every CPU). Returns (inverses, index of the first block
    that is not positive definite or -1).
    """
    nb, k = B.shape[0], B.shape[1]
    out = np.empty_like(B)
    for b in range(nb):
        if k == 1:
            if not B[b, 0, 0] > 0.0:
                return out, b
            out[b, 0, 0] = 1.0 / B[b, 0, 0]
            continue
        Gi, ok = spd_inverse(np.ascontiguousarray(B[b]))
        if not ok:
            return out, b
        for i in range(k):
            for j in range(i + 1):
                out[b, i, j] = Gi[i, j]
                out[b, j, i] = Gi[i, j]
    return out, -1


def _block_inverse(M: sp.csr_matrix, labels: np.ndarray, ncomp: int) -> sp.csr_matrix:
    """Inverse of a block-diagonal M (blocks = connected components), batched by block size."""
    n = M.shape[0]
    sizes = np.bincount(labels, minlength=ncomp)
    order = np.argsort(labels, kind="stable")
    start = np.zeros(ncomp + 1, dtype=np.int64)
    np.cumsum(sizes, out=start[1:])
    local = np.empty(n, dtype=np.int64)
    local[order] = np.arange(n) - start[labels[order]]
    C = M.tocoo()
    rows, cols, vals = [], [], []
    for k in np.unique(sizes):
        comps = np.flatnonzero(sizes == k)
        slot = np.full(ncomp, -1, dtype=np.int64)
        slot[comps] = np.arange(comps.size)
        sel = slot[labels[C.row]] >= 0
        B = np.zeros((comps.size, k, k))
        B[slot[labels[C.row[sel]]], local[C.row[sel]], local[C.col[sel]]] = C.data[sel]
        asym = np.abs(B - B.transpose(0, 2, 1)).max(axis=(1, 2)) > 1e-12 * np.abs(B).max(axis=(1, 2))
        if asym.any():
            bad = comps[np.flatnonzero(asym)[0]]
            raise ProblemError(f"field 'M' is not symmetric in the block of dofs "
                               f"{order[start[bad]:start[bad + 1]].tolist()}")
        Binv, worst = _spd_inverse_blocks(B)
        if worst >= 0:
            bad = comps[worst]
            raise ProblemError(f"field 'M' is singular (not positive definite) in the block of dofs "
                               f"{order[start[bad]:start[bad + 1]].tolist()}")
        if not np.all(np.isfinite(Binv)):
            raise ProblemError("field 'M' has a singular diagonal block")
        dofs = order[start[comps][:, None] + np.arange(k)[None, :]]  # (nc, k)
        rows.append(np.repeat(dofs, k, axis=1).ravel())
        cols.append(np.tile(dofs, (1, k)).ravel())
        vals.append(Binv.ravel())
    Minv = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    Minv.eliminate_zeros()
    return Minv


@njit
def _lower_solve(Lp, Li, Lx, Bp, Bi, Bx, n):
    """X = L^-1 B for a lower-triangular L (n x n, CSC, diagonal stored) and a sparse B (n x k, CSC).

    Gilbert-Peierls: per column of B, the rows reachable from its pattern in L's graph
    (depth-first, in topological order), then the forward substitution on those rows
    only; the cost is that of the flops, proportional to the non-zeros met. Returns X as
    CSC (Xp, Xi, Xx), the rows of a column in topological (not sorted) order. A zero
    diagonal entry gives inf/nan.
    """
    k = Bp.shape[0] - 1
    marked = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    pstack = np.empty(n, dtype=np.int64)
    xi = np.empty(n, dtype=np.int64)
    x = np.zeros(n)
    diag = np.empty(n)
    for j in range(n):
        d = 0.0
        for p in range(Lp[j], Lp[j + 1]):
            if Li[p] == j:
                d += Lx[p]
        diag[j] = d
    cap = max(16, 2 * (Bp[k] - Bp[0]))
    Xp = np.zeros(k + 1, dtype=np.int64)
    Xi = np.empty(cap, dtype=np.int64)
    Xx = np.empty(cap)
    nz = 0
    for c in range(k):
        top = n
        for pb in range(Bp[c], Bp[c + 1]):
            j0 = Bi[pb]
            if marked[j0]:
                continue
            head = 0
            stack[0] = j0
            while head >= 0:
                j = stack[head]
                if not marked[j]:
                    marked[j] = True
                    pstack[head] = Lp[j]
                done = True
                for p in range(pstack[head], Lp[j + 1]):
                    i = Li[p]
                    if i == j or marked[i]:
                        continue
                    pstack[head] = p + 1
                    head += 1
                    stack[head] = i
                    done = False
                    break
                if done:
                    head -= 1
                    top -= 1
                    xi[top] = j
        for pb in range(Bp[c], Bp[c + 1]):
            x[Bi[pb]] += Bx[pb]
        for px in range(top, n):
            j = xi[px]
            xj = x[j] / diag[j]
            x[j] = xj
            if xj != 0.0:
                for p in range(Lp[j], Lp[j + 1]):
                    i = Li[p]
                    if i != j:
                        x[i] -= Lx[p] * xj
        if nz + (n - top) > cap:
            cap = max(2 * cap, nz + (n - top))
            Xi2 = np.empty(cap, dtype=np.int64)
            Xx2 = np.empty(cap)
            Xi2[:nz] = Xi[:nz]
            Xx2[:nz] = Xx[:nz]
            Xi = Xi2
            Xx = Xx2
        for px in range(top, n):
            j = xi[px]
            Xi[nz] = j
            Xx[nz] = x[j]
            nz += 1
            x[j] = 0.0
            marked[j] = False
        Xp[c + 1] = nz
    return Xp, Xi[:nz].copy(), Xx[:nz].copy()


@njit
def _q_blocks(Ap, Aj, Ax, f, Hp, Hj, Hx, w, q):
    """q = H^T (A f) + w for CSR A (n x n, an M^-1) and CSR H (n x 3m), summed in the order of
    scipy's CSR and CSC products (so q is the one of ``H.T @ (A @ f) + w``, bit for bit)."""
    n = f.shape[0]
    v = np.empty(n)
    for i in range(n):
        s = 0.0
        for p in range(Ap[i], Ap[i + 1]):
            s += Ax[p] * f[Aj[p]]
        v[i] = s
    y = np.zeros(q.shape[0])
    for j in range(n):
        vj = v[j]
        for p in range(Hp[j], Hp[j + 1]):
            y[Hj[p]] += Hx[p] * vj
    for i in range(q.shape[0]):
        q[i] = y[i] + w[i]


@njit
def _same_bits(a, seen):
    """True when a and seen (both float64, same size) hold the same bits; then seen is left, else set to a."""
    x = a.view(np.int64)
    y = seen.view(np.int64)
    same = True
    for i in range(x.shape[0]):
        if x[i] != y[i]:
            same = False
            break
    if not same:
        seen[:] = a
    return same


@njit
def _q_from_v(v, Hp, Hj, Hx, w, q):
    """q = H^T v + w for CSR H (n x 3m), in the order of scipy's CSC product (``H.T @ v + w``)."""
    y = np.zeros(q.shape[0])
    for j in range(v.shape[0]):
        vj = v[j]
        for p in range(Hp[j], Hp[j + 1]):
            y[Hj[p]] += Hx[p] * vj
    for i in range(q.shape[0]):
        q[i] = y[i] + w[i]


class _Derived(dict):
    """What a problem keeps of its own derived data (e.g. its local form).

    Not part of the problem's state: a pickled or copied problem comes back without
    it (it is rebuilt on first use).
    """

    __slots__ = ()

    def __reduce__(self):
        return (_Derived, ())


@dataclass(frozen=True, eq=False)
class GlobalContactProblem:
    """Global frictional-contact problem M v = f + H r, u = H^T v + w.

    Parameters
    ----------
    M : (n, n) sparse
        Mass matrix (kg, kg m^2), symmetric positive definite.
    H : (n, 3m) sparse
        Contact operator: u = H^T v + w.
    f : (n,) array
        Free impulse M v_free (N s): M v_free = f.
    w : (3m,) array
        Constant part of the relative velocity (m/s), e.g. driven walls.
    mu, cohesion, ids, info, source
        As in :class:`ContactProblem`.

    Notes
    -----
    M and H are taken as immutable once the problem is built (as a ContactProblem's
    W is): the factorisation of M and the local form (:meth:`local_form`) are kept
    with the problem. f, w, mu and the cohesion are read at every solve.
    """

    M: sp.csr_matrix
    H: sp.csr_matrix
    f: np.ndarray
    w: np.ndarray
    mu: np.ndarray
    cohesion: np.ndarray | None = None
    ids: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    source: str = ""
    #: derived data kept with the problem (:class:`_Derived`): "local", the kept local form, and
    #: "f_w", copies of the f and w its q was computed from
    _derived: dict = field(default_factory=_Derived, init=False, repr=False, compare=False)

    def __post_init__(self):
        src = self.source
        f = _vector("f", self.f, source=src)
        n = f.size
        w = _vector("w", self.w, source=src)
        if w.size % 3:
            raise ProblemError(f"{src + ': ' if src else ''}field 'w' has {w.size} entries, not a multiple of 3")
        m = w.size // 3
        M = _matrix("M", self.M, (n, n), source=src)
        H = _matrix("H", self.H, (n, 3 * m), source=src)
        if n and (M.diagonal() <= 0).any():
            i = int(np.flatnonzero(M.diagonal() <= 0)[0])
            raise ProblemError(f"{src + ': ' if src else ''}field 'M' has a non-positive diagonal entry "
                               f"{M.diagonal()[i]} at dof {i}")
        mu, c = _check_mu_c(self.mu, self.cohesion, m, src)
        ids = None if self.ids is None else _ids(self.ids, src)
        if ids is not None and ids.size != m:
            raise ProblemError(f"{src + ': ' if src else ''}field 'ids' has {ids.size} entries, expected {m}")
        for name, val in (("f", f), ("w", w), ("M", M), ("H", H), ("mu", mu), ("cohesion", c), ("ids", ids)):
            object.__setattr__(self, name, val)
        object.__setattr__(self, "info", dict(self.info))

    @property
    def m(self) -> int:
        """Number of contacts."""
        return self.w.size // 3

    @property
    def n(self) -> int:
        """Number of degrees of freedom."""
        return self.f.size

    @property
    def c(self) -> np.ndarray:
        """(m,) cohesion impulses, zeros when the problem has none."""
        return self.cohesion if self.cohesion is not None else np.zeros(self.m)

    @cached_property
    def _solver(self):
        """M^-1 applied block by block when M is block-diagonal, else by sparse LU."""
        comps = _block_components(self.M, max_block=256)
        if comps is not None:
            Minv = _block_inverse(self.M, comps[1], comps[0])
            return ("blocks", Minv)
        lu = spla.splu(self.M.tocsc())
        return ("lu", lu)

    def solve_M(self, B):
        """M^-1 B for a vector or a sparse/dense matrix B (never a dense M^-1)."""
        kind, S = self._solver
        if kind == "blocks":
            return S @ B
        if sp.issparse(B):
            B = B.toarray()
        return S.solve(np.asarray(B, dtype=np.float64))

    def free_velocity(self) -> np.ndarray:
        """v_free = M^-1 f (n,)."""
        return np.asarray(self.solve_M(self.f)).reshape(-1)

    def velocity(self, r: np.ndarray) -> np.ndarray:
        """v = M^-1 (f + H r) (n,)."""
        return np.asarray(self.solve_M(self.f + self.H @ r)).reshape(-1)

    def _delassus(self) -> sp.csr_matrix:
        """W = H^T M^-1 H (3m, 3m), sparse, 1/kg.

        Block-diagonal M (connected blocks of at most 256 dofs): H^T (M^-1 H), M^-1
        kept block by block. Otherwise, with the sparse LU Pr M Pc = L U (so
        M^-1 = Pc U^-1 L^-1 Pr): W = Z^T Y with Y = L^-1 (Pr H) and Z = U^-T (Pc^T H),
        both by sparse triangular solves with sparse right-hand sides
        (:func:`_lower_solve`), whose cost is that of the non-zeros they meet.
        """
        kind, S = self._solver
        if kind == "blocks":
            X = S @ self.H.tocsc()
            return (self.H.T @ X).tocsr()
        n, k = self.H.shape
        Hc = self.H.tocsc()
        L = S.L.tocsc()
        Ut = S.U.tocsr()    # U^T as CSC: the arrays of U's CSR form
        Y = _lower_solve(L.indptr, L.indices, L.data, Hc.indptr, S.perm_r[Hc.indices].astype(np.int64), Hc.data, n)
        Z = _lower_solve(Ut.indptr, Ut.indices, Ut.data, Hc.indptr, S.perm_c[Hc.indices].astype(np.int64),
                         Hc.data, n)
        Ym = sp.csc_matrix((Y[2], Y[1], Y[0]), shape=(n, k))
        Zm = sp.csc_matrix((Z[2], Z[1], Z[0]), shape=(n, k))
        return (Zm.T @ Ym).tocsr()

    def _free_q(self, out: np.ndarray) -> np.ndarray:
        """q = H^T M^-1 f + w written into ``out`` (3m,), m/s (the sums of ``H.T @ (M^-1 f) + w``)."""
        kind, S = self._solver
        H = self.H
        if kind == "blocks":
            _q_blocks(S.indptr, S.indices, S.data, self.f, H.indptr, H.indices, H.data, self.w, out)
        else:
            _q_from_v(np.asarray(S.solve(self.f), dtype=np.float64).reshape(-1), H.indptr, H.indices, H.data,
                      self.w, out)
        return out

    def to_local(self) -> ContactProblem:
        """Condense to W = H^T M^-1 H, q = H^T M^-1 f + w (sparse; no dense M^-1 nor dense block).

        Returns a new ContactProblem, independent of this one (see :meth:`_delassus`
        for how W is formed).
        """
        W = self._delassus()
        q = self._free_q(np.empty(3 * self.m))
        return ContactProblem(W, q, self.mu, self.cohesion, self.ids, info=self.info, source=self.source)

    def local_form(self) -> ContactProblem:
        """The local form kept with this problem: :meth:`to_local` on first use, then the same object.

        ``lcpgrain.solve`` hands it to the local solvers, so that a repeated solve of
        one problem neither condenses it again nor rebuilds the solvers' per-problem
        data (NSGS's block rows and work arrays). Its q is recomputed from f and w in
        every call in which their bits differ from the last call's (into the kept
        problem's own q); its mu and cohesion are views of this problem's. Use
        :meth:`to_local` for a problem of one's own.
        """
        d = self._derived
        L = d.get("local")
        if L is None:
            L = d["local"] = self.to_local()
            d["f_w"] = (self.f.copy(), self.w.copy())    # the f and w of the kept q
        else:
            f_seen, w_seen = d["f_w"]
            # both tests run: each refreshes its copy
            if not (_same_bits(self.f, f_seen) & _same_bits(self.w, w_seen)):
                self._free_q(L.q)
        return L

    @staticmethod
    def symmetrise_upper(M: sp.spmatrix, name: str = "M", source: str = "") -> tuple[sp.csr_matrix, bool]:
        """Return M = U + U^T - diag(U) if M holds its upper triangle only.

        An M with every stored entry on or above the diagonal and at least one
        strictly above is taken as an upper triangle (LMGC90's FCLIB files).
        A warning is issued when this happens.
        """
        C = sp.coo_matrix(M)
        if C.nnz and (C.row <= C.col).all() and (C.row < C.col).any():
            warnings.warn(f"{source + ': ' if source else ''}field '{name}' is stored as an upper triangle; "
                          "symmetrised as U + U^T - diag(U)", stacklevel=3)
            U = C.tocsr()
            return (U + U.T - sp.diags(U.diagonal())).tocsr(), True
        return sp.csr_matrix(M), False
