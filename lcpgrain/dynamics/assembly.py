"""Assembly of one step's contact problem: H (sparse), M, and both problem forms.

Degrees of freedom: 6 per body, (v, Omega) with v the centroid velocity (world
frame) and Omega the angular velocity in the BODY frame (omega = R Omega), then
one per force-driven wall (its translation along its normal). For contact a
between bodies A < B with frame rows (n, t1, t2) = F and point p, the relative
velocity of B with respect to A, in the contact frame, is

    u_a = F (v_B + omega_B x (p - x_B) - v_A - omega_A x (p - x_A)) + w_a,

so the rows of J = H^T for body B are [F_i, R_B^T ((p - x_B) x F_i)] and minus
those for A. A wall is always body B: a fixed wall contributes nothing, a
velocity-driven wall the constant w_a = F V_wall, a force-driven wall the column
F n_wall on its dof.

With body-frame angular velocities the mass matrix is CONSTANT: m I_3 and the
body inertia I_body per body, the wall mass per force-driven wall. Its inverse
is assembled once, block by block (never a dense inverse). This keeps the
kinetic energy 1/2 v.M v exact across a step (the energy ledger closes without
an inertia-rotation term). Local form: W = J M^-1 J^T, q = J v_free + w.

Two implementations of the same mathematics:

* ``backend="numba"`` (default): the kernels of
  :mod:`lcpgrain.dynamics._assembly_kernels` build J's CSR arrays, the free
  velocity, q, and W's factors contact by contact (:class:`lcpgrain.problem.BodyForm`),
  from which :meth:`lcpgrain.problem.BodyForm.to_problem` assembles W in 3x3
  block-CSR form (W_ab = sum over the bodies shared by a and b of
  G_a M_body^-1 G_b^T) with the problem's ``split_blocks`` view (what NSGS reads).
  The products are summed in scipy's order: both backends give the same W.
* ``backend="scipy"``: :func:`contact_jacobian` and sparse products
  J (M^-1 J^T); the reference the tests compare the kernels with.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from lcpgrain import _fixed
from lcpgrain.dynamics import _assembly_kernels as _K
from lcpgrain.problem import BodyForm, ContactProblem, GlobalContactProblem, rigid_node_minv

__all__ = ["Assembly", "assemble", "mass_matrix", "contact_jacobian", "generalized_velocity",
           "external_forces", "contact_friction", "gyroscopic", "BACKENDS"]

BACKENDS = ("numba", "scipy")
"""Implementations of :func:`assemble` (see the module docstring)."""

_BACKEND = "numba"
"""The backend :func:`assemble` uses when none is given (tests switch it)."""

_INFO = {"title": "lcpgrain NSCD step", "math_info": "u = W r + q"}
_INT32_MAX = np.iinfo(np.int32).max


def _block_diag_sparse(trans: np.ndarray, rot: np.ndarray, extra: np.ndarray) -> sp.csr_matrix:
    """Block-diagonal (6n + k) matrix: trans[i] I_3, rot[i] (3x3), then diag(extra)."""
    n = trans.shape[0]
    base = 6 * np.arange(n)
    rows = [np.repeat(base, 3) + np.tile(np.arange(3), n)]
    cols = [rows[0]]
    vals = [np.repeat(trans, 3)]
    ii, jj = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    rows.append((base[:, None, None] + 3 + ii[None]).ravel())
    cols.append((base[:, None, None] + 3 + jj[None]).ravel())
    vals.append(rot.reshape(-1))
    k = extra.size
    if k:
        d = 6 * n + np.arange(k)
        rows.append(d); cols.append(d); vals.append(extra)
    N = 6 * n + k
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))


def mass_matrix(model, inverse: bool = False) -> sp.csr_matrix:
    """M (or the inverse of the iteration matrix), (ndof, ndof) sparse, constant (body-frame angular dofs).

    ``inverse=True``: the force-driven walls with :meth:`~lcpgrain.dynamics.model.Model.iteration_masses`
    (their mass, plus the implicit spring's theta h c + theta^2 h^2 k)."""
    if inverse:
        return _block_diag_sparse(1.0 / model.mass, model.inv_inertia, 1.0 / model.iteration_masses())
    return _block_diag_sparse(model.mass, model.inertia, model.wall_masses())


@dataclass
class Assembly:
    """Everything one step needs about its active contacts.

    Attributes
    ----------
    J : (3m, ndof) sparse
        H^T: u = J v + w.
    Minv : (ndof, ndof) sparse
        Inverse mass matrix (block-diagonal).
    w : (3m,) m/s
        Constant part of u (driven walls).
    w_walls : (3m,) m/s
        The part of ``w`` due to velocity-driven walls (their work on the sample).
    v_free : (ndof,) m/s
        Free velocity v- + h M^-1 f_ext.
    f_ext : (ndof,) N
        External forces (gravity, imposed wall forces).
    f_gyro : (ndof,) N m
        Gyroscopic pseudo-torques -Omega x I Omega at the beginning of the step (explicit).
    mu : (m,)
    cohesion : (m,) N s or None

    Notes
    -----
    With the numba backend J is None on construction and the Assembly carries the
    kernels' per-contact blocks (``_blocks``), from which J is built on first access and from which
    :meth:`local`, :meth:`select`, :meth:`relative_velocity` and :meth:`velocity`
    work: J is not read back. Do not edit J in place; build an ``Assembly(...)``
    without ``_blocks`` (the scipy path) to use another J. A step that only uses
    :meth:`relative_velocity`, :meth:`velocity` and :meth:`local` never builds J.
    """

    J: sp.csr_matrix
    Minv: sp.csr_matrix
    w: np.ndarray
    w_walls: np.ndarray
    v_free: np.ndarray
    f_ext: np.ndarray
    f_gyro: np.ndarray
    mu: np.ndarray
    cohesion: np.ndarray | None
    _blocks: "_ContactBlocks | None" = field(default=None, repr=False, compare=False)
    """The kernels' per-contact data (numba backend); None: the scipy reference path."""
    _jacobian: sp.csr_matrix | None = field(default=None, init=False, repr=False, compare=False)
    """J once built from ``_blocks`` (numba backend)."""

    def select(self, idx: np.ndarray, cohesion=None) -> "Assembly":
        """The Assembly of the contacts ``idx`` (integer indices or a boolean mask) only (rows of J, w and mu)."""
        idx = np.asarray(idx)
        idx = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(np.int64, copy=False).reshape(-1)
        rows = (3 * idx[:, None] + np.arange(3)[None, :]).ravel()
        if self._blocks is None:
            return Assembly(self.J[rows], self.Minv, self.w[rows], self.w_walls[rows], self.v_free, self.f_ext,
                            self.f_gyro, self.mu[idx], cohesion)
        blocks = self._blocks.take(idx)
        return _KernelAssembly(None, self.Minv, self.w[rows], self.w_walls[rows], self.v_free, self.f_ext,
                        self.f_gyro, self.mu[idx], cohesion, _blocks=blocks)

    def local(self, ids=None) -> ContactProblem:
        """W = J M^-1 J^T, q = J v_free + w (sparse).

        With the numba backend the problem is W's factors' (:meth:`BodyForm.to_problem`:
        W in 3x3 block-CSR form, its ``split_blocks`` view, the body form); it is
        validated as any other (finite values, shapes, mu, cohesion).
        """
        if self._blocks is None:
            W = (self.J @ (self.Minv @ self.J.T)).tocsr()
            q = self.J @ self.v_free + self.w
            return ContactProblem(W, q, self.mu, self.cohesion, ids=ids, info=dict(_INFO))
        return self._blocks.local(self.v_free, self.w, self.mu, self.cohesion, ids)

    def relative_velocity(self, v: np.ndarray) -> np.ndarray:
        """u = J v + w (3m,) for generalized velocities v (ndof,) (the same as ``J @ v + w``)."""
        if self._blocks is None:
            return self.J @ v + self.w
        u = np.empty(self.w.size)
        B = self._blocks
        _K._relative_velocity(B.node, B.G, B.n, np.ascontiguousarray(v, dtype=np.float64), self.w, u)
        return u

    def velocity(self, r: np.ndarray) -> np.ndarray:
        """v+ = v_free + M^-1 J^T r (ndof,) for reactions r (3m,) (the same as ``v_free + Minv @ (J.T @ r)``)."""
        if self._blocks is None:
            return self.v_free + self.Minv @ (self.J.T @ r)
        B = self._blocks
        out = np.empty(self.v_free.size)
        _K._impulse_velocity(B.node, B.G, B.n, B.data.inv_mass, B.data.inv_inertia, B.data.fw_inv_mass,
                             np.ascontiguousarray(r, dtype=np.float64), self.v_free, out)
        return out

    def global_form(self, M: sp.csr_matrix, ids=None) -> GlobalContactProblem:
        """M v+ = M v_free + H r, u = H^T v+ + w."""
        return GlobalContactProblem(M, self.J.T.tocsr(), M @ self.v_free, self.w, self.mu, self.cohesion, ids=ids,
                                    info={"title": "lcpgrain NSCD step", "math_info": "M v = f + H r, u = H^T v + w"})


class _KernelAssembly(Assembly):
    """An :class:`Assembly` of the numba backend: J is built from ``_blocks`` on first access."""

    @property
    def J(self) -> sp.csr_matrix:
        if self._jacobian is None:
            self._jacobian = self._blocks.jacobian()
        return self._jacobian

    @J.setter
    def J(self, value) -> None:
        self._jacobian = value


def generalized_velocity(model, state) -> np.ndarray:
    """(ndof,) stacked (v, Omega = R^T omega) per body, then the force-driven walls' normal speeds."""
    n = model.n
    V = np.empty(model.ndof)
    V[:6 * n].reshape(n, 6)[:, :3] = state.v
    V[:6 * n].reshape(n, 6)[:, 3:] = np.einsum("nji,nj->ni", state.R, state.w)
    for j, k in enumerate(model.force_walls):
        V[6 * n + j] = _fixed.dot(state.wall_velocity[k], np.asarray(model.walls[k].normal))
    return V


def contact_jacobian(model, state, contacts) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """J = H^T (3m, ndof), w (3m,) and its velocity-driven walls' part w_walls (3m,) for ``contacts``.

    The scipy reference implementation (the numba backend builds the same J in
    :func:`lcpgrain.dynamics._assembly_kernels._jacobian_fill`).
    """
    n = model.n
    m = len(contacts)
    F = contacts.frames()  # (m, 3, 3) rows n, t1, t2
    p = contacts.point
    a = contacts.body_a
    b = contacts.body_b
    rows, cols, vals = [], [], []
    r3 = 3 * np.arange(m)[:, None] + np.arange(3)[None, :]  # (m, 3)
    for body, sign, sel in ((b, 1.0, b < n), (a, -1.0, np.ones(m, bool))):
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        bi = body[idx]
        d = p[idx] - state.x[bi]  # (k, 3)
        Fi = F[idx]  # (k, 3, 3)
        lin = sign * Fi
        ang = sign * np.einsum("kji,krj->kri", state.R[bi], np.cross(d[:, None, :], Fi))  # R^T (d x F_i)
        blk = np.concatenate([lin, ang], axis=2)  # (k, 3, 6)
        rows.append(np.repeat(r3[idx], 6, axis=1).ravel())
        cols.append((6 * bi[:, None, None] + np.arange(6)[None, None, :]).repeat(3, axis=1).ravel())
        vals.append(blk.ravel())
    w = np.zeros(3 * m)
    w_walls = np.zeros(3 * m)
    fw = {k: j for j, k in enumerate(model.force_walls)}
    wall_idx = np.flatnonzero(b >= n)
    if wall_idx.size:
        k_of = b[wall_idx] - n
        for k in np.unique(k_of):
            sel = wall_idx[k_of == k]
            wall = model.walls[k]
            if wall.mode == "velocity":
                vel = _fixed.matvec(F[sel], state.wall_velocity[k])  # (s, 3)
                w[r3[sel]] += vel
                w_walls[r3[sel]] += vel
            elif wall.mode == "force":
                col = _fixed.matvec(F[sel], np.asarray(wall.normal))  # (s, 3)
                rows.append(r3[sel].ravel())
                cols.append(np.full(3 * sel.size, 6 * n + fw[k]))
                vals.append(col.ravel())
    J = sp.csr_matrix((np.concatenate(vals) if vals else np.zeros(0),
                       (np.concatenate(rows) if rows else np.zeros(0, int),
                        np.concatenate(cols) if cols else np.zeros(0, int))), shape=(3 * m, model.ndof))
    return J, w, w_walls


def gyroscopic(model, V: np.ndarray) -> np.ndarray:
    """(ndof,) the gyroscopic pseudo-torque -Omega x (I Omega) on the angular dofs (N m)."""
    n = model.n
    g = np.zeros(model.ndof)
    Om = V[:6 * n].reshape(n, 6)[:, 3:]
    g[:6 * n].reshape(n, 6)[:, 3:] = -np.cross(Om, np.einsum("nij,nj->ni", model.inertia, Om))
    return g


def external_forces(model, state) -> np.ndarray:
    """(ndof,) gravity on the bodies, imposed forces on the force-driven walls (N)."""
    n = model.n
    f = np.zeros(model.ndof)
    f[:6 * n].reshape(n, 6)[:, :3] = model.mass[:, None] * model.gravity[None, :]
    for j, k in enumerate(model.force_walls):
        f[6 * n + j] = model.walls[k].force
    return f


def contact_friction(model, contacts) -> np.ndarray:
    """(m,) friction per contact: model.mu between bodies, the wall's (or mu_wall) with walls."""
    n = model.n
    mu = np.full(len(contacts), model.mu)
    wall = contacts.body_b >= n
    if wall.any():
        per_wall = np.array([model.mu_wall if w.mu is None else w.mu for w in model.walls])
        mu[wall] = per_wall[contacts.body_b[wall] - n]
    return mu


def assemble(model, state, contacts, cohesion=None, Minv=None, gyro: bool = True, *,
             backend: str | None = None) -> Assembly:
    """The Assembly of ``contacts`` at ``state`` (see module docstring).

    Parameters
    ----------
    model : Model
    state : State
    contacts : Contacts
    cohesion : (m,) N s or None
    Minv : sparse, optional
        The model's inverse mass matrix (``model.Minv`` when omitted). The numba
        backend uses the model's per-body mass data; given any other matrix, the
        scipy path is taken so that this very matrix is used.
    gyro : bool
        Include the explicit gyroscopic pseudo-torque in the free velocity.
    backend : {"numba", "scipy"}, optional
        Default: the module's ``_BACKEND`` ("numba").
    """
    backend = _BACKEND if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "numba" and (Minv is None or Minv is model.Minv):
        return _assemble_kernels(model, state, contacts, cohesion, gyro)
    J, w, w_walls = contact_jacobian(model, state, contacts)
    if Minv is None:
        Minv = mass_matrix(model, inverse=True)
    f = external_forces(model, state)
    v0 = generalized_velocity(model, state)
    fg = gyroscopic(model, v0) if gyro else np.zeros_like(f)
    v_free = v0 + model.dt * (Minv @ (f + fg))
    mu = contact_friction(model, contacts)
    return Assembly(J, Minv, w, w_walls, v_free, f, fg, mu, cohesion)


# ------------------------------------------------------------------ numba backend
@dataclass(frozen=True, eq=False)
class _ModelData:
    """Per-model constants of the kernels (arrays, contiguous)."""

    n: int
    ndof: int
    mass: np.ndarray
    inertia: np.ndarray
    inv_inertia: np.ndarray
    inv_mass: np.ndarray
    wall_mode: np.ndarray
    wall_normal: np.ndarray
    wall_dof: np.ndarray
    wall_mu: np.ndarray
    fw_index: np.ndarray
    fw_force: np.ndarray
    fw_mass: np.ndarray
    fw_inv_mass: np.ndarray
    driven: np.ndarray
    wall_normal_tuple: tuple
    key: tuple

    @cached_property
    def node_minv(self) -> np.ndarray:
        """(n + force walls, 6, 6) each node's inverse mass (the body form's ``minv``): a body's
        diag(1/m I_3, I^-1), a force-driven wall's 1/m in its one dof."""
        walls = np.zeros((self.fw_inv_mass.size, 6, 6))
        walls[:, 0, 0] = self.fw_inv_mass
        return np.concatenate([rigid_node_minv(self.inv_mass, self.inv_inertia), walls])


_MODEL_DATA: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_MODES = {"fixed": _K.WALL_FIXED, "velocity": _K.WALL_VELOCITY, "force": _K.WALL_FORCE}


def _model_data(model) -> _ModelData:
    """The kernels' constants of ``model``, built once per model (and again if its arrays are replaced)."""
    key = (id(model.mass), id(model.inertia), id(model.inv_inertia), model.walls, model.mu_wall, model.dt, model.theta)
    d = _MODEL_DATA.get(model)
    if d is not None and d.key == key:
        return d
    walls = model.walls
    fw = [k for k, w in enumerate(walls) if w.mode == "force"]
    dof = np.full(len(walls), -1, dtype=np.int64)
    dof[fw] = np.arange(len(fw))
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    fw_mass = f64(model.iteration_masses()).reshape(-1)   # the iteration matrix's (implicit springs)
    inv_inertia = f64(model.inv_inertia)
    d = _ModelData(
        n=model.n, ndof=model.ndof, mass=f64(model.mass), inertia=f64(model.inertia),
        inv_inertia=inv_inertia, inv_mass=1.0 / f64(model.mass),
        wall_mode=np.array([_MODES[w.mode] for w in walls], dtype=np.int64).reshape(-1),
        wall_normal=f64([w.normal for w in walls]).reshape(-1, 3), wall_dof=dof,
        wall_mu=f64([model.mu_wall if w.mu is None else w.mu for w in walls]).reshape(-1),
        fw_index=np.array(fw, dtype=np.int64).reshape(-1), fw_force=f64([walls[k].force for k in fw]).reshape(-1),
        fw_mass=fw_mass, fw_inv_mass=1.0 / fw_mass,
        driven=np.array([k for k, w in enumerate(walls) if w.mode != "fixed"], dtype=np.int64),
        wall_normal_tuple=tuple(np.asarray(w.normal) for w in walls), key=key)
    _MODEL_DATA[model] = d
    return d


def _index_dtype(*sizes) -> type:
    """int32 when every size fits (scipy keeps int32 index arrays without a copy), else int64."""
    return np.int32 if max(sizes, default=0) < _INT32_MAX else np.int64


@dataclass(frozen=True, eq=False)
class _ContactBlocks:
    """Per-contact slots and J blocks (see :mod:`lcpgrain.dynamics._assembly_kernels`).

    Attributes
    ----------
    node : (m, 2) int64
        Slot 0: body A; slot 1: body B, n + rank of a force-driven wall, or -1.
    G : (m, 2, 3, 6) float64
        J's block of each slot.
    data : _ModelData
    placement : (x (n, 3), R (n, 3, 3)) or None
        The bodies' centroids and rotations at the step (for the body form's clusters).
    """

    node: np.ndarray
    G: np.ndarray
    data: _ModelData
    placement: tuple | None = None

    @property
    def n(self) -> int:
        return self.data.n

    @property
    def m(self) -> int:
        return self.node.shape[0]

    def take(self, idx: np.ndarray) -> "_ContactBlocks":
        """The contacts ``idx`` only."""
        return _ContactBlocks(self.node[idx], self.G[idx], self.data, self.placement)

    def jacobian(self) -> sp.csr_matrix:
        """J (3m, ndof) CSR, columns sorted in each row."""
        m, ndof = self.m, self.data.ndof
        nnz = _K._jacobian_nnz(self.node, self.n)
        it = _index_dtype(nnz, ndof, 3 * m)
        indptr = np.empty(3 * m + 1, dtype=it)
        indices = np.empty(nnz, dtype=it)
        vals = np.empty(nnz)
        _K._jacobian_fill(self.node, self.G, self.n, indptr, indices, vals)
        J = sp.csr_matrix((vals, indices, indptr), shape=(3 * m, ndof))
        J.has_canonical_format = True
        return J

    def local(self, v_free, w, mu, cohesion, ids) -> ContactProblem:
        """The ContactProblem of W's factors (:meth:`lcpgrain.problem.BodyForm.to_problem`)."""
        m, d = self.m, self.data
        q = np.empty(3 * m)
        _K._relative_velocity(self.node, self.G, self.n, v_free, w, q)
        X = _K._minv_jt(self.node, self.G, self.n, d.inv_mass, d.inv_inertia, d.fw_inv_mass)
        rigid = None if self.placement is None else (*self.placement, d.mass, d.inertia)
        return BodyForm(self.node, self.G, X, rigid=rigid, minv=d.node_minv).to_problem(q, mu, cohesion, ids,
                                                                                       info=dict(_INFO))


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _driven_wall_terms(d: _ModelData, contacts, wv, G, w, w_walls) -> None:
    """The driven walls' terms F V (velocity walls, into w) and F n (force walls, into G) with numpy.

    The kernel computes them too; they are redone here with the very product of
    :func:`contact_jacobian` (:func:`lcpgrain._fixed.matvec`), so that both backends
    agree to the last bit and a simulation runs identically with either.
    """
    b = contacts.body_b
    on = np.flatnonzero(b >= d.n)
    if on.size == 0:
        return
    k_of = b[on] - d.n
    for k in d.driven:
        sel = on[k_of == k]
        if sel.size == 0:
            continue
        F = np.stack([contacts.normal[sel], contacts.t1[sel], contacts.t2[sel]], axis=1)
        if d.wall_mode[k] == _K.WALL_VELOCITY:
            vel = _fixed.matvec(F, wv[k])
            rows = (3 * sel[:, None] + np.arange(3)[None, :])
            w[rows] = vel
            w_walls[rows] = vel
        else:
            G[sel, 1, :, 0] = _fixed.matvec(F, np.asarray(d.wall_normal_tuple[k]))


def _assemble_kernels(model, state, contacts, cohesion, gyro) -> Assembly:
    """:func:`assemble` with the numba kernels (same mathematics as the scipy path)."""
    d = _model_data(model)
    wv = _f64(state.wall_velocity).reshape(-1, 3)
    node, G, w, w_walls, mu = _K._contact_blocks(
        np.ascontiguousarray(contacts.body_a, dtype=np.int64), np.ascontiguousarray(contacts.body_b, dtype=np.int64),
        _f64(contacts.point), _f64(contacts.normal), _f64(contacts.t1), _f64(contacts.t2), _f64(state.x),
        _f64(state.R), d.n, d.wall_mode, wv, d.wall_normal, d.wall_dof, d.wall_mu, float(model.mu))
    if d.driven.size:
        _driven_wall_terms(d, contacts, wv, G, w, w_walls)
    # the force-driven walls' speeds as generalized_velocity computes them (same rounding)
    fw_speed = np.array([_fixed.dot(wv[k], np.asarray(d.wall_normal_tuple[k])) for k in d.fw_index],
                        dtype=np.float64)
    _, f, fg, v_free = _K._free_velocity(_f64(state.v), _f64(state.R), _f64(state.w), d.mass, d.inertia,
                                         d.inv_inertia, _f64(model.gravity), fw_speed, d.fw_force, d.fw_mass,
                                         float(model.dt), bool(gyro))
    return _KernelAssembly(None, model.Minv, w, w_walls, v_free, f, fg, mu, cohesion,
                           _blocks=_ContactBlocks(node, G, d, (_f64(state.x), _f64(state.R))))
