"""The global problem M v = f + H r, u = H^T v + w (:class:`GlobalContactProblem`) and its condensation."""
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
from lcpgrain.problem import _kernels as _K
from lcpgrain.problem._fields import ProblemError, mu_and_cohesion, contact_ids, matrix, vector
from lcpgrain.problem.local import ContactProblem

__all__ = ["GlobalContactProblem"]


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
        f = vector("f", self.f, source=src)
        n = f.size
        w = vector("w", self.w, source=src)
        if w.size % 3:
            raise ProblemError(f"{src + ': ' if src else ''}field 'w' has {w.size} entries, not a multiple of 3")
        m = w.size // 3
        M = matrix("M", self.M, (n, n), source=src)
        H = matrix("H", self.H, (n, 3 * m), source=src)
        if n and (M.diagonal() <= 0).any():
            i = int(np.flatnonzero(M.diagonal() <= 0)[0])
            raise ProblemError(f"{src + ': ' if src else ''}field 'M' has a non-positive diagonal entry "
                               f"{M.diagonal()[i]} at dof {i}")
        mu, c = mu_and_cohesion(self.mu, self.cohesion, m, src)
        ids = None if self.ids is None else contact_ids(self.ids, src)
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

    @classmethod
    def from_body_form(cls, problem: ContactProblem) -> "GlobalContactProblem":
        """The global form M v = H r, u = H^T v + q of a local ``problem`` that carries W's factors.

        M is block-diagonal, node by node the inverse of the body form's ``minv``
        (:class:`lcpgrain.problem.BodyForm`) on the node's dofs (1 on a dof it does not
        have: decoupled, no contact touches it); H = J^T from G;
        f = 0 and w = q (q is the relative velocity of the free motion). The global
        problem keeps ``problem`` as its local form (:meth:`local_form`),
        so W is not formed again. Used by solvers that factorise the bodies' system instead
        of sweeping W (the global SOCP of ``method="clarabel"``).

        Raises
        ------
        ProblemError
            Without the node masses, or with a node block that is not positive definite.
        """
        bf = problem.body_form
        if bf is None or bf.minv is None:
            raise ProblemError(f"{problem.source + ': ' if problem.source else ''}body form without node masses "
                               f"(minv): no global form")
        nn, m = bf.minv.shape[0], bf.m
        Mb = np.empty_like(bf.minv)
        bad = _K._node_masses(bf.minv, Mb)
        if bad >= 0:
            raise ProblemError(f"body form: node {bad}'s inverse mass block is not positive definite")
        blk = np.arange(nn)[:, None, None] * 6
        rows = np.broadcast_to(blk + np.arange(6)[None, :, None], Mb.shape).ravel()
        cols = np.broadcast_to(blk + np.arange(6)[None, None, :], Mb.shape).ravel()
        keep = Mb.ravel() != 0.0
        M = sp.csr_matrix((Mb.ravel()[keep], (rows[keep], cols[keep])), shape=(6 * nn, 6 * nn))
        on = bf.node >= 0                                             # (m, 2)
        a, sl = np.nonzero(on)
        r = (3 * a[:, None, None] + np.arange(3)[None, :, None]) + np.zeros((1, 1, 6), dtype=np.int64)
        c = (6 * bf.node[a, sl][:, None, None] + np.arange(6)[None, None, :]) + np.zeros((1, 3, 1), dtype=np.int64)
        J = sp.csr_matrix((bf.G[a, sl].ravel(), (r.ravel(), c.ravel())), shape=(3 * m, 6 * nn))
        J.eliminate_zeros()
        g = cls(M, J.T.tocsr(), np.zeros(6 * nn), np.array(problem.q, dtype=np.float64), problem.mu,
                problem.cohesion, problem.ids, source=problem.source)
        g._derived["local"] = problem
        g._derived["f_w"] = (g.f.copy(), g.w.copy())
        return g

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
