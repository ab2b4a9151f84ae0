"""Fragment factorisations kept from one condensed solve to the next (:class:`CondensationCache`)."""
from __future__ import annotations

import math

import numpy as np

from lcpgrain._numba import njit
from lcpgrain.solvers import SolverOptionError
from lcpgrain.solvers.condensed._factor import Factor

__all__ = ['CondensationCache', 'REFINE_REUSE']

#: the reuse tolerance of ``rtol="refine"``: each refinement step then gains about 1e-4 or more
REFINE_REUSE = 1e-7


@njit
def _within(A, B, tol):
    """max |A - B| <= tol on the lower triangle of two square arrays (what :func:`lcpgrain._fixed.pivoted_cholesky` reads)."""
    for i in range(A.shape[0]):
        for j in range(i + 1):
            if abs(A[i, j] - B[i, j]) > tol:
                return False
    return True


@njit
def _align(Wn, Wr, cs):
    """Tangent-frame rotations taking Wn (the problem's frames) to Wr (a factor's); max |Q Wn Q^T - Wr|.

    Per contact b, the rotation R_b = [[c, -s], [s, c]] of its tangent frame is fitted
    (orthogonal Procrustes) on the normal rows, which a tangent rotation leaves alone:
    Wn[n_a, t_b] = Wr[n_a, t_b] R_b for every contact a of the fragment. Written to
    cs (f, 2); (1, 0) where the fit is undetermined. The returned mismatch (m/s per N s,
    over the block lower triangle) is what decides: the fit is only a candidate.
    """
    f = cs.shape[0]
    M = np.zeros((f, 2))          # per b: (M11 + M22, M21 - M12) of M = X_b^T X'_b
    for a in range(f):            # row by row (contiguous)
        for b in range(f):
            x1 = Wr[3 * a, 3 * b + 1]
            x2 = Wr[3 * a, 3 * b + 2]
            y1 = Wn[3 * a, 3 * b + 1]
            y2 = Wn[3 * a, 3 * b + 2]
            M[b, 0] += x1 * y1 + x2 * y2
            M[b, 1] += x2 * y1 - x1 * y2
    for b in range(f):
        c = M[b, 0]
        s = M[b, 1]
        h = math.hypot(c, s)
        if h > 0.0:
            cs[b, 0] = c / h
            cs[b, 1] = s / h
        else:
            cs[b, 0] = 1.0
            cs[b, 1] = 0.0
    err = 0.0
    Y = np.empty((3, 3))
    for a in range(f):            # block (a, b) of Q Wn Q^T: rows turned by R_a, columns by R_b
        ca = cs[a, 0]
        sa = cs[a, 1]
        for b in range(a + 1):
            cb = cs[b, 0]
            sb = cs[b, 1]
            for q in range(3):
                x0 = Wn[3 * a, 3 * b + q]
                x1 = Wn[3 * a + 1, 3 * b + q]
                x2 = Wn[3 * a + 2, 3 * b + q]
                Y[0, q] = x0
                Y[1, q] = ca * x1 - sa * x2
                Y[2, q] = sa * x1 + ca * x2
            for p in range(3):
                y1 = Y[p, 1]
                y2 = Y[p, 2]
                e0 = abs(Y[p, 0] - Wr[3 * a + p, 3 * b])
                e1 = abs(cb * y1 - sb * y2 - Wr[3 * a + p, 3 * b + 1])
                e2 = abs(sb * y1 + cb * y2 - Wr[3 * a + p, 3 * b + 2])
                err = max(err, e0, e1, e2)
    return err


class CondensationCache:
    """Fragment factorisations kept from one condensed solve to the next (option ``cache``).

    While a grain's bonds stick its W_FF, written in the frames of its bond points, is
    the same step after step but for the tangent frames: W_FF is invariant under a
    rigid motion of the fragment, but the engine picks each contact's tangents
    (t1, t2) as a fixed function of the normal in the world frame
    (:func:`lcpgrain.dynamics.detection.contact_frames`), so when the grain turns they
    turn about n with respect to it, and W_FF' = Q^T W_FF Q with Q = diag(1, R(theta_a))
    per contact. A factor of W_FF is therefore kept with the matrix it factorised;
    for a later W_FF' of the same contacts (same ids), with the rotations fitted by
    :func:`_align`, on the lower triangle (the part the factorisation reads):

    - ``hits`` / ``rotated``: ``max |Q W_FF' Q^T - W_FF| <= rtol max |W_FF|`` (Q = I for a
      hit): the factor is reused; W_FE and q_F are rotated into its frames, C and g
      recomputed (they change every step), the recovered r_F rotated back;
    - ``misses``: a fresh factorisation (new key, or a larger change).

    The comparison is always with the matrix that was factorised (no drift over
    steps). Keys are the ``ids`` of the fragment's contacts (sorted), so a problem
    without ids, or with repeated ids, is not cached; a fragment whose contacts
    change (a bond breaks) has a new key. Entries not used by a solve are dropped
    at its end: the cache holds the fragments of the last solve only. Whatever it
    holds, the solver's error is measured on the whole problem every round.

    Parameters
    ----------
    rtol : float, None, "auto" or "refine"
        Reuse tolerance, relative to the largest entry of W_FF, a float in [0, 1e-6).
        Default 1e-13 (a few times the step-to-step round-off of W_FF: a reused factor
        is one that would be computed again). None: min(1e-8, 1e-4 tol) for a solve to
        ``tol``. "auto": None's value when the condensed problem is assembled from the
        rigid clusters (option ``body_form``: S does not depend on the factors), else
        1e-13. "refine": when the condensed problem comes from the rigid clusters, reuse
        while W_FF is within :data:`REFINE_REUSE` and refine each recovery against the true
        W_FF (:meth:`Fragment.recover`): the bond reactions those of a fresh factor to the
        change of W_FF's range (about that tolerance), F rigid to rounding, the condensed
        problem untouched; else 1e-13. Why and what each costs: docs/tuning.md
        ("Condensation of rigid bonds").

    Attributes
    ----------
    stats : dict
        Counts over the solves since construction: ``solves``, ``fragments`` (looked
        up), ``hits``, ``rotated``, ``misses`` (as above), ``changed`` (misses whose
        key was cached but whose W_FF differed beyond rtol).
    last : dict or None
        The same counts for the last solve that used the cache (None when its
        problem had no usable ids).
    """

    def __init__(self, rtol: float | str | None = 1e-13):
        if not (rtol is None or rtol in ("auto", "refine") or (isinstance(rtol, float) and 0.0 <= rtol < 1e-6)):
            raise SolverOptionError(f"CondensationCache rtol must be 'auto', 'refine', None or a float in [0, 1e-6), "
                                    f"got {rtol!r}")
        self.rtol = rtol
        self._rtol = 0.0
        self.refining = False
        self._entries: dict = {}
        self._rank_tol = None
        self.stats = {"solves": 0, "fragments": 0, "hits": 0, "rotated": 0, "misses": 0, "changed": 0}
        self.last = None

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Forget every factor (the counts are kept)."""
        self._entries.clear()

    def _begin(self, rank_tol: float, tol: float, clusters: bool = False) -> dict:
        if rank_tol != self._rank_tol:   # factors of another pivot threshold are not reused
            self._entries.clear()
            self._rank_tol = rank_tol
        rtol = self.rtol
        self.refining = rtol == "refine" and clusters
        if rtol == "auto":
            rtol = None if clusters else 1e-13
        elif rtol == "refine":
            rtol = REFINE_REUSE if clusters else 1e-13
        self._rtol = min(1e-8, 1e-4 * float(tol)) if rtol is None else rtol
        self.stats["solves"] += 1
        return {}

    def _factor(self, key: bytes, WFF: np.ndarray, rank_tol: float, used: dict, counts: dict):
        """(factor, cs): the cached factor for ``key`` if WFF matches it (see the class notes), else a new one."""
        counts["fragments"] += 1
        fa = self._entries.get(key)
        if fa is not None and fa.W.shape == WFF.shape:
            tol = self._rtol * fa.scale
            if _within(WFF, fa.W, tol):
                counts["hits"] += 1
                used[key] = fa
                return fa, None
            cs = np.empty((WFF.shape[0] // 3, 2))
            err = _align(WFF, fa.W, cs)
            if err <= tol:
                counts["rotated"] += 1
                used[key] = fa
                return fa, cs
            counts["changed"] += 1
        counts["misses"] += 1
        fa = Factor(WFF, rank_tol)      # may raise Singular
        used[key] = fa
        return fa, None

    def _end(self, used: dict, counts: dict) -> None:
        self._entries = used
        self.last = counts
        for k, v in counts.items():
            self.stats[k] += v
