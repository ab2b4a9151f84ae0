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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from lcpgrain.problem import ContactProblem, GlobalContactProblem

__all__ = ["Assembly", "assemble", "world_inertia", "mass_matrix"]


def world_inertia(R: np.ndarray, I_body: np.ndarray) -> np.ndarray:
    """(n, 3, 3) R I R^T."""
    return np.einsum("nij,njk,nlk->nil", R, I_body, R)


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
    """M (or M^-1), (ndof, ndof) sparse, constant (body-frame angular dofs)."""
    fw = model.force_walls
    wm = np.array([model.walls[k].mass for k in fw], dtype=float)
    if inverse:
        return _block_diag_sparse(1.0 / model.mass, model.inv_inertia, 1.0 / wm)
    return _block_diag_sparse(model.mass, model.inertia, wm)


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

    def select(self, idx: np.ndarray, cohesion=None) -> "Assembly":
        """The Assembly of the contacts ``idx`` only (rows of J, w and mu)."""
        rows = (3 * np.asarray(idx)[:, None] + np.arange(3)[None, :]).ravel()
        return Assembly(self.J[rows], self.Minv, self.w[rows], self.w_walls[rows], self.v_free, self.f_ext,
                        self.f_gyro, self.mu[idx], cohesion)

    def local(self, ids=None) -> ContactProblem:
        """W = J M^-1 J^T, q = J v_free + w (sparse)."""
        W = (self.J @ (self.Minv @ self.J.T)).tocsr()
        q = self.J @ self.v_free + self.w
        return ContactProblem(W, q, self.mu, self.cohesion, ids=ids,
                              info={"title": "lcpgrain NSCD step", "math_info": "u = W r + q"})

    def global_form(self, M: sp.csr_matrix, ids=None) -> GlobalContactProblem:
        """M v+ = M v_free + H r, u = H^T v+ + w."""
        return GlobalContactProblem(M, self.J.T.tocsr(), M @ self.v_free, self.w, self.mu, self.cohesion, ids=ids,
                                    info={"title": "lcpgrain NSCD step", "math_info": "M v = f + H r, u = H^T v + w"})


def generalized_velocity(model, state) -> np.ndarray:
    """(ndof,) stacked (v, Omega = R^T omega) per body, then the force-driven walls' normal speeds."""
    n = model.n
    V = np.empty(model.ndof)
    V[:6 * n].reshape(n, 6)[:, :3] = state.v
    V[:6 * n].reshape(n, 6)[:, 3:] = np.einsum("nji,nj->ni", state.R, state.w)
    for j, k in enumerate(model.force_walls):
        V[6 * n + j] = state.wall_velocity[k] @ np.asarray(model.walls[k].normal)
    return V


def contact_jacobian(model, state, contacts) -> tuple[sp.csr_matrix, np.ndarray]:
    """J = H^T (3m, ndof) and the velocity-wall term w (3m,) for ``contacts``."""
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
                vel = F[sel] @ state.wall_velocity[k]  # (s, 3)
                w[r3[sel]] += vel
                w_walls[r3[sel]] += vel
            elif wall.mode == "force":
                col = F[sel] @ np.asarray(wall.normal)  # (s, 3)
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


def assemble(model, state, contacts, cohesion=None, Minv=None, gyro: bool = True) -> Assembly:
    """The Assembly of ``contacts`` at ``state`` (see module docstring)."""
    J, w, w_walls = contact_jacobian(model, state, contacts)
    if Minv is None:
        Minv = mass_matrix(model, inverse=True)
    f = external_forces(model, state)
    v0 = generalized_velocity(model, state)
    fg = gyroscopic(model, v0) if gyro else np.zeros_like(f)
    v_free = v0 + model.dt * (Minv @ (f + fg))
    mu = contact_friction(model, contacts)
    return Assembly(J, Minv, w, w_walls, v_free, f, fg, mu, cohesion)
