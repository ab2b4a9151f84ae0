"""The local problem u = W r + q (:class:`ContactProblem`), W's block views and its factors (:class:`BodyForm`)."""
from __future__ import annotations

from dataclasses import KW_ONLY, dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lcpgrain.problem import _kernels as _K
from lcpgrain.problem._fields import ProblemError, mu_and_cohesion, contact_ids, matrix, vector

__all__ = ["ContactProblem", "BlockStructure", "BodyForm", "rigid_node_minv"]

_INT32_MAX = np.iinfo(np.int32).max


def _index_dtype(*sizes) -> type:
    """int32 when every size fits (scipy keeps int32 index arrays without a copy), else int64."""
    return np.int32 if max(sizes, default=0) < _INT32_MAX else np.int64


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



def rigid_node_minv(inv_mass: np.ndarray, inv_inertia: np.ndarray) -> np.ndarray:
    """(n, 6, 6) rigid nodes' inverse masses for :attr:`BodyForm.minv`: diag(1/m I_3, I^-1).

    Parameters
    ----------
    inv_mass : (n,) 1/kg
    inv_inertia : (n, 3, 3) 1/(kg m^2), in the frame of the nodes' angular dofs
    """
    n = inv_mass.shape[0]
    out = np.zeros((n, 6, 6))
    out[np.arange(n), np.arange(3)[:, None], np.arange(3)[:, None]] = inv_mass[None, :]
    out[:, 3:, 3:] = inv_inertia
    return out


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
        inertias (n, 3, 3) kg m^2. Nodes >= n are then one-dof walls (only the first
        column of their G and X is read). The condensation uses it to write its rigid
        clusters in this form.
    minv : (n_nodes, 6, 6) float64 or None
        Each node's inverse mass matrix in its dofs (X[a, s] = G[a, s] minv[node]^T), 1/kg
        and 1/(kg m^2); a dof a node does not have (a one-dof wall's padding) has a zero
        row and column. Needed by :meth:`lcpgrain.problem.GlobalContactProblem.from_body_form` only; may
        cover more nodes than the contacts touch.

    Notes
    -----
    :meth:`to_problem` assembles W from the factors and returns the problem that carries
    them (``problem.body_form``): the engine's assembly and the rigid-fragment
    condensation (:mod:`lcpgrain.solvers.condensed`) build their problems so. W stays
    the problem's definition (the error is measured with it).

    References
    ----------
    Jean M. (1999) The non-smooth contact dynamics method, Comput. Methods Appl.
    Mech. Engrg. 177, 235-257 (NLGS on the body velocities).
    """

    __slots__ = ("node", "G", "X", "rigid", "minv")

    def __init__(self, node, G, X, rigid=None, minv=None):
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
        if minv is not None:
            minv = np.ascontiguousarray(minv, dtype=np.float64)
            if minv.ndim != 3 or minv.shape[1:] != (6, 6) or (m and minv.shape[0] <= node.max()):
                raise ProblemError(f"body form: minv must be (n_nodes, 6, 6) with n_nodes > {node.max() if m else -1}, "
                                   f"got shape {minv.shape}")
            if not np.isfinite(minv).all():
                raise ProblemError("body form: minv has non-finite entries")
        self.node, self.G, self.X, self.rigid, self.minv = node, G, X, rigid, minv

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

    def _assemble(self):
        """W's split view (:attr:`ContactProblem.split_blocks`) and W as a scalar CSR, from the kernels."""
        m = self.m
        n_bodies = self.rigid[0].shape[0] if self.rigid is not None else self.n_nodes
        indptr, indices = _K._delassus_pattern(self.node, self.n_nodes)
        nb = indices.size
        it = _index_dtype(9 * nb, 3 * m)
        off_indptr = np.empty(m + 1, dtype=np.int64)
        off_indices = np.empty(nb - m, dtype=np.int64)
        off_data = np.empty((nb - m, 3, 3))
        dblocks = np.empty((m, 3, 3))
        w_indptr = np.empty(3 * m + 1, dtype=it)
        w_indices = np.empty(9 * nb, dtype=it)
        w_data = np.empty(9 * nb)
        fill = _K._delassus_fill_parallel if nb >= _K.PARALLEL_BLOCKS else _K._delassus_fill
        fill(self.node, self.G, self.X, n_bodies, indptr, indices, off_indptr, off_indices, off_data, dblocks,
             w_indptr, w_indices, w_data)
        W = sp.csr_matrix((w_data, w_indices, w_indptr), shape=(3 * m, 3 * m))
        W.has_canonical_format = True
        return (off_indptr, off_indices, off_data, dblocks, np.ones(m, dtype=bool)), W

    def delassus(self) -> sp.csr_matrix:
        """W = J M^-1 J^T (3m, 3m) CSR, 1/kg: the W of :meth:`to_problem`."""
        return self._assemble()[1]

    def to_problem(self, q, mu, cohesion=None, ids=None, *, info: dict | None = None, source: str = "",
                   elastic_bonds: bool = False) -> "ContactProblem":
        """The local problem u = W r + q with W = J M^-1 J^T assembled from these factors.

        W is summed in the order of scipy's ``J @ (Minv @ J.T)``; the problem comes with
        its split view (:attr:`ContactProblem.split_blocks`) and carries this form.

        Parameters
        ----------
        q : (3m,) m/s
        mu, cohesion, ids, info, source, elastic_bonds
            As in :class:`ContactProblem`.
        """
        split, W = self._assemble()
        return ContactProblem(W, q, mu, cohesion, ids, info={} if info is None else info, source=source,
                              split_blocks=split, body_form=self, elastic_bonds=elastic_bonds)

    def take(self, idx: np.ndarray) -> "BodyForm":
        """The contacts ``idx`` only (same nodes)."""
        return BodyForm(self.node[idx], self.G[idx], self.X[idx], self.rigid, self.minv)


class _GivenOrComputed:
    """A field of a frozen problem that its constructor may be given, else computed on first read.

    ``compute(problem)`` builds the value from the problem's other fields; the value is
    then kept with the problem (as :func:`functools.cached_property` keeps its value).
    A frozen dataclass refuses assignment, so only its constructor sets the field.
    """

    def __init__(self, compute):
        self._compute = compute
        self.__doc__ = compute.__doc__

    def __set_name__(self, owner, name):
        self._name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return None                   # the field's default (dataclasses reads it on the class)
        value = obj.__dict__.get(self._name)
        if value is None:
            value = obj.__dict__[self._name] = self._compute(obj)
        return value

    def __set__(self, obj, value):
        obj.__dict__[self._name] = value


def _given(problem, name: str):
    """The value of a :class:`_GivenOrComputed` field if given or computed already, else None."""
    return problem.__dict__.get(name)


def _blocks_of(problem: "ContactProblem") -> BlockStructure:
    """W as 3x3 block-CSR with the diagonal positions (built once).

    From the split view when it is there (:attr:`split_blocks`, merging the diagonal
    blocks back into it), else from W's CSR arrays in one pass; either way the blocks
    of scipy's BSR conversion of W.
    """
    sb = _given(problem, "split_blocks")
    if sb is not None:
        return BlockStructure(*_K._blocks_from_split(*sb))
    W = problem.W if problem.W.has_sorted_indices else problem.W.sorted_indices()
    return BlockStructure(*_K._csr_blocks(W.indptr, W.indices, W.data, problem.m))


def _split_of(problem: "ContactProblem") -> tuple:
    """W split as (indptr, indices, data) of the off-diagonal blocks, the diagonal blocks
    (m, 3, 3) and a (m,) bool mask of present diagonal blocks (what NSGS sweeps)."""
    B = problem.blocks
    return _K._split_of_blocks(B.indptr, B.indices, B.data, B.diag)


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
    split_blocks : tuple or None, keyword
        W's split view (see the attribute) when the builder has it; must be W's (not
        checked). None: computed from W on first read.
    blocks : BlockStructure or None, keyword
        W's block-CSR view when the builder has it; must be W's. None: computed on first read.
    body_form : BodyForm or None, keyword
        W's factors when the builder knows them (:meth:`BodyForm.to_problem`); None: none.
    elastic_bonds : bool, keyword
        The bond rows of W carry a compliance (the engine's elastic bonds): the bonds
        are not rigid, so ``auto`` does not condense them. Default False.

    Raises
    ------
    ProblemError
        On wrong shapes, non-finite values, negative mu or cohesion, a body form or a
        split view of another size.
    """

    W: sp.csr_matrix
    q: np.ndarray
    mu: np.ndarray
    cohesion: np.ndarray | None = None
    ids: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    source: str = ""
    _: KW_ONLY
    split_blocks: tuple | None = _GivenOrComputed(_split_of)
    blocks: BlockStructure | None = _GivenOrComputed(_blocks_of)
    body_form: BodyForm | None = None
    elastic_bonds: bool = False

    def __post_init__(self):
        src = self.source
        where = f"{src}: " if src else ""
        q = vector("q", self.q, source=src)
        if q.size % 3:
            raise ProblemError(f"{where}field 'q' has {q.size} entries, not a multiple of 3")
        m = q.size // 3
        W = matrix("W", self.W, (3 * m, 3 * m), source=src)
        mu, c = mu_and_cohesion(self.mu, self.cohesion, m, src)
        ids = None if self.ids is None else contact_ids(self.ids, src)
        if ids is not None and ids.size != m:
            raise ProblemError(f"{where}field 'ids' has {ids.size} entries, expected {m}")
        form = self.body_form
        if form is not None and not isinstance(form, BodyForm):
            raise ProblemError(f"{where}field 'body_form' must be a BodyForm, got {type(form).__name__}")
        if form is not None and form.m != m:
            raise ProblemError(f"{where}body form has {form.m} contacts, the problem {m}")
        sb = _given(self, "split_blocks")
        if sb is not None and (len(sb) != 5 or np.shape(sb[3]) != (m, 3, 3) or np.shape(sb[0]) != (m + 1,)):
            raise ProblemError(f"{where}field 'split_blocks' is not the split view of {m} contacts")
        B = _given(self, "blocks")
        if B is not None and (not isinstance(B, BlockStructure) or B.indptr.shape != (m + 1,)):
            raise ProblemError(f"{where}field 'blocks' is not a BlockStructure of {m} contacts")
        if not isinstance(self.elastic_bonds, bool):
            raise ProblemError(f"{where}field 'elastic_bonds' must be a bool, got {self.elastic_bonds!r}")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "cohesion", c)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "info", dict(self.info))

    def __repr__(self) -> str:
        return (f"ContactProblem(W={self.W!r}, q={self.q!r}, mu={self.mu!r}, cohesion={self.cohesion!r}, "
                f"ids={self.ids!r}, info={self.info!r}, source={self.source!r}, elastic_bonds={self.elastic_bonds!r})")

    @property
    def m(self) -> int:
        """Number of contacts."""
        return self.q.size // 3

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

    def velocity(self, r: np.ndarray) -> np.ndarray:
        """u = W r + q for reactions r (3m,)."""
        return self.W @ r + self.q

    def describe(self) -> str:
        """One line: contacts, nnz, mu range, cohesion, asymmetry."""
        nc = 0 if self.cohesion is None else int(np.count_nonzero(self.cohesion))
        return (f"{self.m} contacts, nnz(W) {self.W.nnz}, mu in [{self.mu.min() if self.m else 0:g}, "
                f"{self.mu.max() if self.m else 0:g}], {nc} cohesive, asymmetry {self.asymmetry:.2e}")
