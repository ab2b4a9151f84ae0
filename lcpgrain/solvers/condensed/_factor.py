"""One fragment's condensation: the pivoted Cholesky of its scaled W_FF, its coupling C and g, the recovery."""
from __future__ import annotations

import math

import numpy as np

from lcpgrain._fixed import lower_inverse, lower_matmul, matvec_nb, pivoted_cholesky, gram, spd_inverse, tmatvec_nb
from lcpgrain._numba import njit
from lcpgrain.solvers.condensed._fragments import dofs


class Factor:
    """The part of a fragment's condensation that depends on W_FF only (what a cache keeps).

    Scaling D (per contact: sqrt(W_nn) on the normal row, sqrt((W_t1t1 + W_t2t2) / 2)
    on both tangent rows: the same in every tangent basis, so D commutes with a
    rotation of the tangent frame and the minimum-norm recovery does not depend on
    that arbitrary basis). Pivoted Cholesky D^-1 W_FF D^-1 = L_f L_f^T (rank k, L11
    its k x k pivot block), G = L_f^T L_f: C = L11^-1 (D^-1 W_FE)[piv],
    g = L11^-1 (D^-1 q_F)[piv], r_F = -D^-1 L_f G^-1 (g + C r_E). L11^-1 and G^-1
    are kept explicitly (k x k; G's condition is that of the scaled W_FF on its
    range), so that a reused factor costs two small products per step.

    Attributes
    ----------
    W : (3f, 3f) float
        The W_FF factorised (m/s per N s), in the frames it was given in.
    scale : float
        max |W| (m/s per N s).
    d, dinv : (3f,) float
        D and D^-1.
    pk : (k,) int64
        The pivot rows.
    Li, Gi : (k, k) float
        L11^-1 (lower triangular) and G^-1.
    Lf : (3f, k) float
    rank : int
    """

    __slots__ = ("W", "scale", "d", "dinv", "pk", "Li", "Gi", "Lf", "rank")

    def __init__(self, WFF, rank_tol):
        diag = np.diag(WFF)
        if not np.all(diag > 0):
            raise Singular
        dd = diag.reshape(-1, 3)
        s = np.empty_like(dd)
        s[:, 0] = dd[:, 0]
        s[:, 1] = s[:, 2] = 0.5 * (dd[:, 1] + dd[:, 2])
        d = np.sqrt(s.reshape(-1))
        dinv = 1.0 / d
        A = WFF * dinv[:, None] * dinv[None, :]
        Lf, pk, Li, Gi, ok = _factor_kernel(A, float(rank_tol))
        if not ok:
            raise Singular
        k = pk.shape[0]
        self.W = WFF
        self.scale = float(np.abs(WFF).max())
        self.d = d
        self.dinv = dinv
        self.pk = pk
        self.Li = Li
        self.Gi = Gi
        self.Lf = Lf
        self.rank = int(k)


@njit
def _factor_kernel(A, rank_tol):
    """Pivoted Cholesky A = Lf Lf^T (rank k, pivots pk), L11^-1 and G^-1 = (Lf^T Lf)^-1; (Lf, pk, Li, Gi, ok)."""
    Lf, pk, k = pivoted_cholesky(A, rank_tol)
    if k < 1:
        return Lf, pk, np.zeros((0, 0)), np.zeros((0, 0)), False
    L11 = np.empty((k, k))
    for t in range(k):
        for c in range(k):
            L11[t, c] = Lf[pk[t], c]
    Li = lower_inverse(L11)
    Gi, ok = spd_inverse(gram(Lf))
    return Lf, pk, Li, Gi, ok


class Fragment:
    """One intact fragment's condensation (see the module docstring and :class:`Factor`).

    ``cs`` (f, 2) or None: cos and sin of the rotation of each contact's tangent frame
    from the frames ``factor`` was computed in to the problem's (see
    :class:`CondensationCache`); None: the same frames.

    ``direct`` (the condensed problem assembled from the rigid clusters, which needs
    only C^T g of the fragment): C is not formed; C^T g = W_EF W_FF^+ q_F and the
    recovery are solves with W_FF, ``WFF`` the fragment's own W_FF. With a factor of
    another W_FF (a cache's reuse) each solve is refined against ``WFF``: x <- x -
    P (W_FF x - b), P the factor's minimum-norm inverse (at most :data:`REFINE_STEPS`
    steps, until the correction is below :data:`REFINE_RTOL` of x). W_EF W_FF^+ q_F is
    then that of a fresh factor to rounding (W_EF vanishes on the null space of W_FF),
    F rigid to rounding, and the recovered r_F differs from the fresh minimum-norm one
    only by a null-space part of the order of the change of W_FF.
    """

    __slots__ = ("F", "dofs", "E", "dofs_E", "C", "g", "factor", "cs", "rank", "range_defect", "direct", "WFF",
                 "WFE", "qF", "Ctg", "steps")

    def __init__(self, F, factor, WFE, E, qF, cs=None, direct=False, WFF=None):
        self.F = F
        self.dofs = dofs(F)
        self.E = E
        self.dofs_E = dofs(E)
        self.factor = factor
        self.cs = cs
        self.rank = factor.rank
        self.direct = bool(direct)
        if not self.direct:
            # C, g (in the factor's frames), and the part of q_F outside range(W_FF): what
            # is left of u_F after the recovery
            self.C, self.g, self.range_defect = _couple(factor.Li, factor.pk, factor.dinv, factor.d, factor.Lf, WFE,
                                                        qF, _NO_ROTATION if cs is None else cs, cs is not None)
            self.WFF = self.WFE = self.qF = self.Ctg = None
            self.steps = 0
            return
        self.C = self.g = None
        self.WFF = factor.W if WFF is None else WFF
        self.WFE = WFE
        self.qF = np.ascontiguousarray(qF, dtype=np.float64)
        self.steps = 0 if self.WFF is factor.W else REFINE_STEPS
        z, self.range_defect = self._solve(self.qF)
        self.Ctg = tmatvec_nb(WFE, z)

    def _solve(self, b):
        """(x, |W_FF x - b|): x = W_FF^+ b (refined with a reused factor)."""
        fa = self.factor
        cs = _NO_ROTATION if self.cs is None else self.cs
        return _solve_refined(self.WFF, b, fa.Lf, fa.Gi, fa.Li, fa.pk, fa.dinv, cs, self.cs is not None, self.steps,
                              REFINE_RTOL)

    def coupled_q(self) -> np.ndarray:
        """C^T g = W_EF W_FF^+ q_F (E's part of the condensed free velocity: q_c = q_E - C^T g)."""
        return self.Ctg if self.direct else tmatvec_nb(self.C, self.g)

    def recover(self, rE: np.ndarray) -> np.ndarray:
        """r_F = -D^-1 L_f G^-1 (g + C r_E) = -W_FF^+ (q_F + W_FE r_E): the minimum-norm reactions that keep F rigid."""
        rE = np.ascontiguousarray(rE, dtype=np.float64)
        if self.direct:
            return -self._solve(self.qF + matvec_nb(self.WFE, rE))[0]
        fa = self.factor
        r = -(fa.dinv * _recover(fa.Lf, fa.Gi, self.g, self.C, rE))
        if self.cs is not None:          # back into the problem's frames
            r = _rotate_rows(r.reshape(-1, 1), self.cs, -1.0).reshape(-1)
        return r


#: most refinement steps of a solve with a reused factor (each about 1/30 of a factorisation)
REFINE_STEPS = 4
#: a refinement stops when its correction is below this fraction of the solution (rounding, for 3f ~ 160)
REFINE_RTOL = 1e-14


@njit
def _apply_pinv(v, Lf, Gi, Li, pk, dinv, cs, rotate):
    """P v = D^-1 L_f G^-1 L11^-1 (D^-1 v)[pk] (the factor's minimum-norm inverse), v and P v in the problem's frames."""
    n = v.shape[0]
    k = pk.shape[0]
    if rotate:                            # into the factor's frames
        v = _rotate_rows(v.reshape(-1, 1), cs, 1.0).reshape(-1)
    yk = np.empty(k)
    for t in range(k):
        yk[t] = dinv[pk[t]] * v[pk[t]]
    x = matvec_nb(Lf, matvec_nb(Gi, matvec_nb(Li, yk)))
    for i in range(n):
        x[i] *= dinv[i]
    if rotate:
        x = _rotate_rows(x.reshape(-1, 1), cs, -1.0).reshape(-1)
    return x


@njit
def _solve_refined(W, b, Lf, Gi, Li, pk, dinv, cs, rotate, steps, rtol):
    """(x, |W x - b|): x = P b, then x <- x - P (W x - b) at most ``steps`` times, until the
    correction is below rtol |x| (the residual is the one before the last correction)."""
    x = _apply_pinv(b, Lf, Gi, Li, pk, dinv, cs, rotate)
    n = x.shape[0]
    res = 0.0
    for it in range(steps + 1):
        rho = matvec_nb(W, x)
        res = 0.0
        for i in range(n):
            rho[i] -= b[i]
            res += rho[i] * rho[i]
        if it == steps:
            break
        dx = _apply_pinv(rho, Lf, Gi, Li, pk, dinv, cs, rotate)
        xx = 0.0
        dd = 0.0
        for i in range(n):
            x[i] -= dx[i]
            xx += x[i] * x[i]
            dd += dx[i] * dx[i]
        if dd <= rtol * rtol * xx:
            break
    return x, math.sqrt(res)


@njit
def _recover(Lf, Gi, g, C, rE):
    """Lf G^-1 (g + C r_E)."""
    y = matvec_nb(C, rE)
    for i in range(y.shape[0]):
        y[i] += g[i]
    return matvec_nb(Lf, matvec_nb(Gi, y))


@njit
def _rotate_rows(X, cs, sign):
    """Rotate the tangent rows of X (3f, n): contact i's rows (t1, t2) by R(sign theta_i).

    cs (f, 2): cos, sin of theta_i. sign +1: from the problem's frames into the frames
    of a cached factor (x_ref = R x); -1: back (x = R^T x_ref). Returns a new array.
    """
    Y = X.copy()
    f = cs.shape[0]
    n = X.shape[1]
    for i in range(f):
        c = cs[i, 0]
        s = sign * cs[i, 1]
        for j in range(n):
            x1 = X[3 * i + 1, j]
            x2 = X[3 * i + 2, j]
            Y[3 * i + 1, j] = c * x1 - s * x2
            Y[3 * i + 2, j] = s * x1 + c * x2
    return Y


@njit
def _couple(Li, pk, dinv, d, Lf, WFE, qF, cs, rotate):
    """C = L11^-1 (D^-1 W_FE)[pk], g = L11^-1 y[pk] and the range defect ||D (y - Lf g)||, y = D^-1 q_F.

    With ``rotate``, W_FE's rows and q_F are first turned into the factor's frames
    (``cs``, see :func:`_rotate_rows`).
    """
    n, e = WFE.shape
    k = pk.shape[0]
    y = np.empty(n)
    for i in range(n // 3):
        c = cs[i, 0] if rotate else 1.0
        s = cs[i, 1] if rotate else 0.0
        r0 = 3 * i
        y[r0] = dinv[r0] * qF[r0]
        y[r0 + 1] = dinv[r0 + 1] * (c * qF[r0 + 1] - s * qF[r0 + 2])
        y[r0 + 2] = dinv[r0 + 2] * (s * qF[r0 + 1] + c * qF[r0 + 2])
    X = np.empty((k, e))
    yk = np.empty(k)
    for t in range(k):
        r = pk[t]
        i = r // 3
        comp = r - 3 * i
        yk[t] = y[r]
        if comp == 0 or not rotate:
            for j in range(e):
                X[t, j] = dinv[r] * WFE[r, j]
        else:
            c = cs[i, 0]
            s = cs[i, 1]
            a1 = 3 * i + 1
            if comp == 1:
                for j in range(e):
                    X[t, j] = dinv[r] * (c * WFE[a1, j] - s * WFE[a1 + 1, j])
            else:
                for j in range(e):
                    X[t, j] = dinv[r] * (s * WFE[a1, j] + c * WFE[a1 + 1, j])
    C = lower_matmul(Li, X)
    g = matvec_nb(Li, yk)
    res = y - matvec_nb(Lf, g)
    defect = 0.0
    for i in range(n):
        defect += (d[i] * res[i]) ** 2
    return C, g, math.sqrt(defect)


_NO_ROTATION = np.zeros((0, 2))


class Singular(Exception):
    """A fragment whose scaled W_FF cannot be factorised (a zero diagonal)."""
