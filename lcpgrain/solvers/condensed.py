"""Rigid-fragment condensation for bonded problems (``method="condensed"``).

Why bonded problems are slow
----------------------------
A breakable grain is a cluster of tetrahedra held by cohesive bond points (3 per
internal face, 54 per star grain of 12 tetrahedra). While its bonds stick the
cluster moves as ONE rigid body: the bond points of an intact fragment F carry
3 |F| unknowns but W_FF = H_F^T M^-1 H_F has rank 6 n_F - 6 only (66 of 162 for
a 12-tetrahedron grain). Gauss-Seidel over these points sees each contact with
the compliance of two light tetrahedra, not of the whole grain, and must
rebuild the rigid-body response of every grain from its bonds, sweep after
sweep. Measured on an engine step of 14 grains (815 contacts,
benchmarks/bonded_solve.py --spectrum): the diagonally scaled W has its smallest
nonzero eigenvalue at 4.4e-4 (condition 2.1e4 on its range), its slowest modes
carried half by the bond rows; one grain's W_FF alone is well conditioned
(eigenvalues 0.22-7.5); with the grains rigid (the condensed problem below) the
smallest is 0.017 (condition 950). NSGS stalls near 1e-3 on such steps at 1k
and 10k contacts.

What this method does
---------------------
It eliminates the sticking bonds exactly (static condensation, the rigid
motions of each intact fragment as the coarse space) and solves the problem of
the rigid fragments, then recovers the bond reactions:

1. Fragments: connected components of the cohesive contacts (c_a > 0) over the
   block graph of W (two bond points share a block when they share a body;
   bond points of different fragments never do). All other contacts form E.
2. Per fragment, a pivoted Cholesky of the diagonally scaled W_FF
   (:func:`lcpgrain._fixed.pivoted_cholesky`, the factor of LAPACK's ``dpstrf`` in a
   fixed order of operations: D^-1 W_FF D^-1 = L_f L_f^T with rank k) gives, exactly on
   the range of W_FF (where W_FE and, up to round-off, q_F lie),

       W_EF W_FF^+ W_FE = C^T C,   C = L11^-1 (D^-1 W_FE)[piv]     (k x 3|E_F|)

   (the same for every generalised inverse, since W_FE lies in range(W_FF)).
3. Condensed problem on E, u_E = S r_E + q_c with S = W_EE - sum_F C_F^T C_F
   and q_c = q_E - sum_F C_F^T g_F (g_F = L11^-1 (D^-1 q_F)[piv]): the same
   Coulomb law (and cohesion for bond points of released fragments, below).
   It is the problem of the packing with every intact fragment rigid. Its
   duplicate contacts (a hull vertex of a grain is a vertex of several of its
   tetrahedra: as many contact points at one place, the same constraint once
   the grain is rigid) are merged (:func:`_merge_duplicates`: 1,977 contacts
   become 474 on a 10k-contact sample). It is solved by ``coarse`` (default:
   NSGS, then Newton if NSGS stalls), warm-started from r0.
4. Recovery: the minimum-norm (in D-scaled variables) reactions that keep every
   fragment rigid, r_F = -D^-1 L_f (L_f^T L_f)^-1 (g_F + C_F r_E). Then
   u_F = 0 up to the part of q_F outside range(W_FF) (round-off), and u_E and
   the residual on E are those of the condensed problem.
5. The recovered bond reactions must lie in their shifted cones. Where they do
   not, the null space of W_FF (the redundancy of the bonds) is used: NSGS on
   the fragment's own bond problem with r_E frozen (well conditioned: a rigid
   cluster alone), warm-started from the minimum-norm reactions. A fragment
   whose bonds cannot hold it rigid (that NSGS does not bring its residual and
   its velocities below the target in ``fragment_sweeps`` sweeps) is released:
   its bond points join E, as ordinary cohesive contacts, and the next round
   condenses the others again.
6. Rounds stop when the error of the whole problem (measured on it, every
   round) is <= tol. The condensed problem's tolerance is set from the ratio
   of the two problems' normalisations and tightened, from the current
   iterate, while the residual left is on E.

Everything is bounded by counts (rounds, sweeps), never by the clock (the
caller's ``time_limit`` excepted). On a problem without cohesion the method is
the coarse method on the whole problem.

Between engine steps (option ``cache``, a :class:`CondensationCache` that the
:class:`lcpgrain.dynamics.simulation.Simulation` keeps): the factorisation of
step 2 depends on W_FF only, which stays the same while a grain's bonds stick
(up to the rotation of its contacts' tangent frames, which the cache fits and
undoes); it is reused, keyed on the fragment's contact ids and checked against
the matrix it factorised, and only C, g (W_FE, q_F change every step) are
recomputed. W is read through its split view (``problem.split_blocks``, which the
assembly fills), the grouping, the gathering of W_FF and W_FE, the assembly of the
condensed problem and the duplicate test of step 3 are numba kernels. Measured on
the 850-grain breakable oedometer (49,200 contacts, tol 1e-4, 20 steps,
benchmarks/oedometer.py --cache both, same run on the loaded 2-core machine):
the solve stage 709 ms a step without the cache, 625 ms with it at the default,
exact reuse tolerance (factorisations 438 and 326 ms); in another run 730 ms
without and 410 ms with ``rtol=None``; 845 ms before this rework (same session).
See :class:`CondensationCache`.

In the body form (option ``body_form``, when the problem carries W's factors with the
bodies' placement, :class:`lcpgrain.problem.BodyForm`, as the engine's do): each intact
fragment is one rigid cluster (its tetrahedra's mass, centroid and inertia), the
condensed problem is assembled from the clusters' Jacobian blocks (the Delassus
operator of E on them, which is S in exact arithmetic) and carries its own body form,
so that the coarse NSGS sweeps it at O(1) a contact; only q_c and the recovery use the
fragments' factors. Duplicates are merged on the factors, and a fragment is split at
its hinges (faces left with fewer than 3 bond points between two pieces), since a
hinged grain is no rigid body. On the same loaded 850-grain steps (1.93 % strain,
benchmarks/body_form.py): 2.0x the solve with S's rows, the coarse stage 2-4x.

Limit: the part of q_F outside range(W_FF) (the bonds' drift correction and the
tetrahedra's own gyroscopic terms are consistent with a rigid motion to first
order only; 1e-12..1e-10 of ||q|| on the samples measured) cannot be cancelled
by any reaction while the bonds stick, so below about 1e-9 the error of a
bonded problem is out of this method's reach (``info["range_defect"]``).

References
----------
Static condensation of rigid clusters: Wilson E. L. (1974) The static
condensation algorithm, IJNME 8; two-level methods with rigid-body coarse spaces:
Farhat C., Roux F.-X. (1991) A method of finite element tearing and
interconnecting, IJNME 32 (the rigid-body modes of floating subdomains);
pivoted Cholesky of a semidefinite matrix: Higham N. J. (1990) Analysis of the
Cholesky decomposition of a semi-definite matrix, in Reliable Numerical
Computation, Oxford.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from lcpgrain import _fixed
from lcpgrain._fixed import (gram, gram_into, lower_inverse, lower_matmul, matvec_nb, pivoted_cholesky, spd_inverse,
                             tmatvec_nb)
from lcpgrain._numba import njit
from lcpgrain.problem import ContactProblem
from lcpgrain.residual import fc3d_error, natural_map
from lcpgrain.solvers import SolverOptionError, finish, make_options

__all__ = ["Options", "solve_condensed", "fragments", "CondensationCache"]

_COARSE = ("nsgs", "newton", "auto", "prox")


_BIG_COARSE = 2000  # condensed contacts from which the coarse Newton gets 5 steps to beat NSGS (Options)
_RANK_TOL = 1e-10  # pivot threshold of the pivoted Cholesky of a scaled W_FF (Options.rank_tol)

@dataclass(frozen=True)
class Options:
    """Options of ``method="condensed"``.

    Attributes
    ----------
    coarse : str
        Method for the condensed problem: "auto" (NSGS with ``coarse_iter`` sweeps,
        then, if NSGS stalls or hits that cap, Newton on the condensed problem, as
        :mod:`lcpgrain.solvers.auto` does), "nsgs" (NSGS only: bounded cost),
        "newton" or "prox".
    coarse_iter : int
        Iteration cap of one coarse solve (sweeps for NSGS); ``max_iter`` of the
        call caps the total over the rounds. The merged condensed problem of a
        10k-contact sample has 1/40 of the blocks of the whole problem: 20,000 of
        its sweeps cost about 500 sweeps of the whole problem.
    rounds : int
        Condense-solve-recover rounds at most.
    rank_tol : float
        Relative pivot threshold of the pivoted Cholesky of each scaled W_FF
        (whose nonzero eigenvalues are about 0.2-7 on star grains).
    fragment_sweeps : int
        Sweep cap of the NSGS on one fragment's bonds (r_E frozen); a fragment
        that does not reach its target within it is released.
    tighten : float
        In (0, 1): when the residual left is on E, the next coarse tolerance is
        the current one times max(tighten, 0.5 tol / error).
    polish_sweeps : int
        After the rounds, if the whole problem is still above tol: NSGS sweeps
        on the whole problem from the best iterate (0: none).
    max_fragment : int
        Fragments of more contacts are not condensed (their dense W_FF would cost
        (3 |F|)^3); a star grain has 54 bond points.
    merge : bool
        Merge the duplicate contacts of the condensed problem (see
        :func:`_merge_duplicates`; their free velocities may differ by
        min(1e-8, 0.01 tol) ||q_c|| at most).
    coarse_anderson : int
        Anderson memory of the coarse NSGS when ``coarse`` is "auto" (0: the plain
        sweep; see :func:`lcpgrain.solvers.nsgs.solve_nsgs`'s ``anderson``). Measured
        on loaded steps of the 60-grain breakable oedometer (4.2k contacts, about
        1k in the condensed problem, tol 1e-4, from the engine's warm start;
        ``benchmarks/jammed_dump.py --breakable``): memory 5 is 1.1-25x faster on
        13 of 14 dumped steps (0.7x on one of 0.1 s), and converges on the 4 where
        the plain sweep stalls at 1.1e-4 to 4.8e-4 (plate stress 31-62 kPa). The engine run of 420 steps:
        66 s of solves against 111 s, 163 sweeps a step against 2196 over steps
        201-340 (the jam, up to 50 kPa). At tol 1e-6 both end near 2e-6 on most
        loaded steps (the coarse NSGS stalls, its Newton does not get there). These
        figures were taken before ``auto``'s ``fallback_check``, which the coarse
        solve inherits: it only shortens the coarse solves that end stalled.
        With Anderson, the reactions of a hyperstatic condensed problem are not
        reproduced by rounding-level changes of W (the cache's); the velocities are.
    coarse_stall : int
        Stagnation window (sweeps) of the coarse NSGS when ``coarse`` is "auto",
        before its Newton. With Anderson the error has plateaus of up to about 3000
        sweeps (as in :mod:`lcpgrain.solvers.auto`). On the 7 loaded steps of that
        run at 56-70 kPa where memory 5 with a 2000-sweep window stalled (1.3e-4 to
        4.4e-4): 5000 sweeps converge 2 of them, 10000 3, the plain sweep with 10000
        2; still stalled at 1.1e-4 to 2.6e-4. 5000, as ``auto``'s first phase.
    coarse_fallback_check : int or None
        ``fallback_check`` of the coarse ``auto`` (:mod:`lcpgrain.solvers.auto`): its
        Newton, after a stalled coarse NSGS, is stopped after this many steps unless
        it is below NSGS's error by then. None (default): 5 on a condensed problem of
        2,000 contacts or more, auto's own 50 below. On 30 loaded steps of the
        850-grain breakable oedometer (2.4 % strain, tol 1e-4, from its checkpoint;
        5.6k condensed contacts, Newton steps of about 0.4 s; the same 30 steps, the
        machine otherwise idle) 5 gives 2.9 s a step against 5.1 s with 50 (the slowest
        step 8.6 s against 34 s), every step converged either way; starting that
        Newton from NSGS's iterate instead gave 4.2 s (one step of 38 s: a slow
        Newton that does converge). On small
        problems Newton is what converges: the bonded column with one hinged grain
        (tests/test_body_form.py) at tol 1e-8 needs more than 5 of its steps.
    cache : CondensationCache or None
        Fragment factorisations kept between calls (the engine keeps one per
        :class:`lcpgrain.dynamics.simulation.Simulation`); None: every fragment is
        factorised. ``info["cache"]`` then counts this call's hits.
    body_form : bool
        When the problem carries W's factors with the bodies' placement
        (:class:`lcpgrain.problem.BodyForm`, as the engine's do), give the condensed
        problem its own: each condensed fragment one rigid cluster (mass, centroid
        and inertia of its tetrahedra), so that the coarse NSGS sweeps in the body
        form, O(1) a contact, instead of S's rows (a grain's condensed contacts are
        all coupled: 36 blocks a row on the loaded 850-grain step). S itself is then
        assembled from the clusters (W_EE - sum C^T C is, in exact arithmetic, the
        Delassus operator of E on the rigid clusters: static condensation onto the
        rigid motions, module docstring), so that it does not depend on the
        fragments' factors (only q_c and the recovery do). Not used when the
        problem's body form does not have W's diagonal blocks (relative 1e-8). A
        fragment whose bonds do not hold it rigid (rank of W_FF below 6 n - 6: a hinge
        left by partial breakage) is then not condensed: its bonds join the condensed
        problem as cohesive contacts, as a released fragment's (``info["non_rigid"]``
        counts them). ``info["body_form"]``: whether it was used.
    """

    coarse: str = "auto"
    coarse_iter: int = 20000
    rounds: int = 8
    rank_tol: float = _RANK_TOL
    fragment_sweeps: int = 300
    tighten: float = 0.1
    polish_sweeps: int = 0
    max_fragment: int = 400
    merge: bool = True
    coarse_anderson: int = 5
    coarse_stall: int = 5000
    coarse_fallback_check: int | None = None
    cache: "CondensationCache | None" = None
    body_form: bool = True

    def __post_init__(self):
        if self.cache is not None and not isinstance(self.cache, CondensationCache):
            raise SolverOptionError(f"condensed option 'cache' must be a CondensationCache or None, "
                                    f"got {type(self.cache).__name__}")
        if self.coarse not in _COARSE:
            raise SolverOptionError(f"condensed option 'coarse' must be one of {_COARSE}, got {self.coarse!r}")
        for name in ("coarse_iter", "rounds", "fragment_sweeps", "max_fragment", "coarse_stall"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise SolverOptionError(f"condensed option '{name}' must be an integer >= 1, got {v!r}")
        for name in ("polish_sweeps", "coarse_anderson"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise SolverOptionError(f"condensed option '{name}' must be an integer >= 0, got {v!r}")
        v = self.coarse_fallback_check
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise SolverOptionError(f"condensed option 'coarse_fallback_check' must be None or an integer >= 1, "
                                    f"got {v!r}")
        if not (isinstance(self.rank_tol, float) and 0.0 < self.rank_tol < 1e-2):
            raise SolverOptionError(f"condensed option 'rank_tol' must be a float in (0, 1e-2), got {self.rank_tol!r}")
        for name in ("merge", "body_form"):
            if not isinstance(getattr(self, name), bool):
                raise SolverOptionError(f"condensed option '{name}' must be a bool, got {getattr(self, name)!r}")
        if not (isinstance(self.tighten, float) and 0.0 < self.tighten < 1.0):
            raise SolverOptionError(f"condensed option 'tighten' must be a float in (0, 1), got {self.tighten!r}")


# --------------------------------------------------------------------------- structure

def fragments(problem: ContactProblem) -> list[np.ndarray]:
    """Intact fragments of a bonded problem: the cohesive contacts, grouped.

    Two cohesive contacts (c_a > 0) are in the same fragment when W couples them
    (they share a body), and by transitivity (:func:`_cohesive_components`, union-find
    over W's block pattern: 2-3 ms on the 49k-contact oedometer step where the sparse
    graph route took 20-30 ms).

    Parameters
    ----------
    problem : ContactProblem

    Returns
    -------
    list of (k,) int64 arrays
        The contacts of each fragment, sorted; fragments ordered by their first contact.
    """
    coh = problem.c > 0
    if not coh.any():
        return []
    oi, ox = problem.split_blocks[:2]
    lab = _cohesive_components(oi, ox, coh)
    idx = np.flatnonzero(coh)
    lab = lab[idx]
    order = np.argsort(lab, kind="stable")
    cuts = np.flatnonzero(np.diff(lab[order])) + 1
    return np.split(idx[order], cuts)   # labels are numbered by first contact: groups in that order


@njit
def _root(parent, x):
    """The root of x in the union-find forest ``parent``, halving the path on the way."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit
def _cohesive_components(indptr, indices, coh):
    """Labels (m,) int64 of the connected components of the cohesive contacts.

    Edges: the blocks (a, b) of W's pattern (``indptr``, ``indices``: block CSR, the
    diagonal blocks may be left out) with coh[a] and coh[b] (undirected).
    Components are numbered 0, 1, ... in the order of their first contact; a
    contact without cohesion gets -1.
    """
    m = coh.shape[0]
    parent = np.arange(m)
    for a in range(m):
        if not coh[a]:
            continue
        for k in range(indptr[a], indptr[a + 1]):
            b = indices[k]
            if not coh[b] or b == a:
                continue
            ra = _root(parent, a)
            rb = _root(parent, b)
            if ra != rb:
                if ra < rb:
                    parent[rb] = ra
                else:
                    parent[ra] = rb
    lab = np.full(m, -1, dtype=np.int64)
    n = 0
    for a in range(m):
        if not coh[a]:
            continue
        r = _root(parent, a)
        if lab[r] < 0:       # the root is the component's smallest contact: numbered on first sight
            lab[r] = n
            n += 1
        lab[a] = lab[r]
    return lab


@njit
def _gather(off_indptr, off_indices, off_data, dblocks, F, mark, nmark):
    """Dense W_FF and W_FE of the fragment F (contacts), E_F its neighbours.

    W is given as :attr:`lcpgrain.problem.ContactProblem.split_blocks` (off-diagonal
    blocks in block CSR, diagonal blocks apart). ``mark`` (m,) int64 is all -1 on
    entry and on return; ``nmark`` (m,) int64 likewise. Returns (WFF (3f, 3f),
    WFE (3f, 3e), E_F (e,) sorted).
    """
    f = F.shape[0]
    for i in range(f):
        mark[F[i]] = i
    ne = 0
    for i in range(f):
        a = F[i]
        for k in range(off_indptr[a], off_indptr[a + 1]):
            b = off_indices[k]
            if mark[b] < 0 and nmark[b] < 0:
                nmark[b] = ne
                ne += 1
    E = np.empty(ne, dtype=np.int64)
    j = 0
    for i in range(f):
        a = F[i]
        for k in range(off_indptr[a], off_indptr[a + 1]):
            b = off_indices[k]
            if mark[b] < 0 and nmark[b] >= 0:
                E[j] = b
                j += 1
                nmark[b] = -2 - nmark[b]   # seen: stored once
    E.sort()
    for j in range(ne):
        nmark[E[j]] = j
    WFF = np.zeros((3 * f, 3 * f))
    WFE = np.zeros((3 * f, 3 * ne))
    for i in range(f):
        a = F[i]
        for p in range(3):
            for q in range(3):
                WFF[3 * i + p, 3 * i + q] = dblocks[a, p, q]
        for k in range(off_indptr[a], off_indptr[a + 1]):
            b = off_indices[k]
            if mark[b] >= 0:
                jb = mark[b]
                for p in range(3):
                    for q in range(3):
                        WFF[3 * i + p, 3 * jb + q] = off_data[k, p, q]
            else:
                jb = nmark[b]
                for p in range(3):
                    for q in range(3):
                        WFE[3 * i + p, 3 * jb + q] = off_data[k, p, q]
    for i in range(f):
        mark[F[i]] = -1
    for j in range(ne):
        nmark[E[j]] = -1
    return WFF, WFE, E


@njit
def _outside_blocks(off_indptr, off_indices, off_data, dblocks, has, E, posE):
    """The blocks of W between contacts of E (posE[b] >= 0 for b in E, -1 elsewhere).

    Returns (rows, cols, data): positions in E and the (k, 3, 3) blocks, diagonal
    blocks included (where present), by rows of E then the row's order.
    """
    nE = E.shape[0]
    cnt = 0
    for i in range(nE):
        a = E[i]
        if has[a]:
            cnt += 1
        for k in range(off_indptr[a], off_indptr[a + 1]):
            if posE[off_indices[k]] >= 0:
                cnt += 1
    rows = np.empty(cnt, dtype=np.int64)
    cols = np.empty(cnt, dtype=np.int64)
    data = np.empty((cnt, 3, 3))
    j = 0
    for i in range(nE):
        a = E[i]
        if has[a]:
            rows[j] = i
            cols[j] = i
            data[j] = dblocks[a]
            j += 1
        for k in range(off_indptr[a], off_indptr[a + 1]):
            pb = posE[off_indices[k]]
            if pb >= 0:
                rows[j] = i
                cols[j] = pb
                data[j] = off_data[k]
                j += 1
    return rows, cols, data


class _Factor:
    """The part of a fragment's condensation that depends on W_FF only (what a cache keeps).

    Scaling D (per contact: sqrt(W_nn) on the normal row, sqrt((W_t1t1 + W_t2t2) / 2)
    on both tangent rows: the same in every tangent basis, so D commutes with a
    rotation of the tangent frame and the minimum-norm recovery does not depend on
    that arbitrary basis). Pivoted Cholesky D^-1 W_FF D^-1 = L_f L_f^T (rank k, L11
    its k x k pivot block), G = L_f^T L_f: C = L11^-1 (D^-1 W_FE)[piv],
    g = L11^-1 (D^-1 q_F)[piv], r_F = -D^-1 L_f G^-1 (g + C r_E). L11^-1 and G^-1
    are kept explicitly (66 x 66 on star grains, G's condition that
    of the scaled W_FF on its range, 35 there), so that a reused factor costs two
    small products per step.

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
            raise _Singular
        dd = diag.reshape(-1, 3)
        s = np.empty_like(dd)
        s[:, 0] = dd[:, 0]
        s[:, 1] = s[:, 2] = 0.5 * (dd[:, 1] + dd[:, 2])
        d = np.sqrt(s.reshape(-1))
        dinv = 1.0 / d
        A = WFF * dinv[:, None] * dinv[None, :]
        Lf, pk, Li, Gi, ok = _factor_kernel(A, float(rank_tol))
        if not ok:
            raise _Singular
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


class _Fragment:
    """One intact fragment's condensation (see the module docstring and :class:`_Factor`).

    ``cs`` (f, 2) or None: cos and sin of the rotation of each contact's tangent frame
    from the frames ``factor`` was computed in to the problem's (see
    :class:`CondensationCache`); None: the same frames.
    """

    __slots__ = ("F", "dofs", "E", "dofs_E", "C", "g", "factor", "cs", "rank", "range_defect")

    def __init__(self, F, factor, WFE, E, qF, cs=None):
        self.F = F
        self.dofs = _dofs(F)
        self.E = E
        self.dofs_E = _dofs(E)
        self.factor = factor
        self.cs = cs
        # C, g (in the factor's frames), and the part of q_F outside range(W_FF): what
        # is left of u_F after the recovery
        self.C, self.g, self.range_defect = _couple(factor.Li, factor.pk, factor.dinv, factor.d, factor.Lf, WFE, qF,
                                                    _NO_ROTATION if cs is None else cs, cs is not None)
        self.rank = factor.rank

    def recover(self, rE: np.ndarray) -> np.ndarray:
        """r_F = -D^-1 L_f G^-1 (g + C r_E): the minimum-norm reactions that keep F rigid."""
        fa = self.factor
        r = -(fa.dinv * _recover(fa.Lf, fa.Gi, self.g, self.C, np.ascontiguousarray(rE, dtype=np.float64)))
        if self.cs is not None:          # back into the problem's frames
            r = _rotate_rows(r.reshape(-1, 1), self.cs, -1.0).reshape(-1)
        return r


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


class CondensationCache:
    """Fragment factorisations kept from one condensed solve to the next (option ``cache``).

    Most of a condensed solve's setup on a bonded engine step is the pivoted Cholesky
    of every intact fragment's W_FF (850 of about 160 x 160 on the breakable
    oedometer). While a grain's bonds stick its W_FF, written in the frames of its
    bond points, is the same step after step but for the tangent frames: W_FF is
    invariant under a rigid motion of the fragment, but the engine picks each
    contact's tangents (t1, t2) as a fixed function of the normal in the world frame
    (:func:`lcpgrain.dynamics.detection.contact_frames`), so when the grain turns they
    turn about n with respect to it, and W_FF' = Q^T W_FF Q with Q = diag(1, R(theta_a))
    per contact. A factor of W_FF is therefore kept with the matrix it factorised;
    for a later W_FF' of the same contacts (same ids), with the rotations fitted by
    :func:`_align`, on the lower triangle (the part the factorisation reads):

    - ``hits`` / ``rotated``: max |Q W_FF' Q^T - W_FF| <= rtol max |W_FF| (Q = I for a
      hit; rtol below): the factor is reused; W_FE and q_F are rotated into its frames, C and g
      recomputed (they change every step), the recovered r_F rotated back;
    - ``misses``: a fresh factorisation (new key, or a larger change; refactoring
      on the cached scaling and pivot order was tried and measured no cheaper,
      430-450 us against 410-420 us per star grain: the Cholesky and G, P are
      flop-bound at this size).

    The comparison is always with the matrix that was factorised (no drift over
    steps). Keys are the ``ids`` of the fragment's contacts (sorted), so a problem
    without ids, or with repeated ids, is not cached; a fragment whose contacts
    change (a bond breaks) has a new key. Entries not used by a solve are dropped
    at its end: the cache holds the fragments of the last solve only. Whatever it
    holds, the solver's error is measured on the whole problem every round.

    Parameters
    ----------
    rtol : float, None or "auto"
        Reuse tolerance, relative to the largest entry of W_FF. "auto": None's value
        when the condensed problem is assembled from the rigid clusters (option
        ``body_form``: S does not depend on the factors, only q_c and the recovered
        r_F do, by O(rtol)), else 1e-13. Measured with "auto" on 8 loaded steps of the
        850-grain breakable oedometer (tol 1e-4, resumed at 1.93 % strain,
        benchmarks/oedometer.py --from-checkpoint, same machine load): 1.93 s a step
        against 2.40 s with 1e-13 (factor stage 0.26 s against 0.70 s; 5,936 of 6,800
        fragments reused against 14); on 20 loaded 60-grain steps 122 against 131 ms
        at tol 1e-4. Not the default: in the demo's breaking 40-grain oedometer (tol
        1e-4, 0.3 % strain) it broke 79 bond faces against 28 with 1e-13 (ledger
        closure 2.1e-3 against 3.7e-4, 24 steps not converged against 16, 98 s against
        40 s): the bond reactions a stale factor recovers decide breakage. Default
        1e-13: 30
        times the round-off of W_FF from one step to the next (3e-15, the median
        change measured on the 850-grain oedometer once the tangent rotations are
        taken out), so a reused factor is one that would be computed again: the
        solves give the same iterations, merges and reactions (to 1e-11) as without
        the cache. About half the factors qualify there (the grains at rest): the
        grains that move change by 1e-10..3e-9 a step (their bond points are not
        exactly fixed to the tetrahedra: the gaps the drift correction closes).
        None: min(1e-8, 1e-4 tol) for a solve to ``tol``, which reuses 98 % of the
        factors after the first step. A factor of a W_FF off by delta (entrywise,
        relative) leaves the recovered bond velocities off by
        ||dW r_F|| <= 3 |F| delta max|W_FF| ||r_F||, at most 162 delta relative on star
        grains, 0.016 tol, and the error is measured on the whole problem anyway; but
        the condensed problem's duplicate contacts (equal in exact arithmetic, merged
        by :func:`_merge_duplicates` at 1e-10 of S_aa, much smaller than W_aa) then stay
        apart: 5-16 % more coarse contacts. Measured (benchmarks/oedometer.py, 20
        steps, same run): at tol 1e-4 the solve stage falls to 0.56 of the uncached
        one with None against 0.88 with 1e-13, the same coarse iterations; at tol 1e-6
        one step of four took 2,056 coarse sweeps against 767, the reactions differ
        from the uncached ones as much as the problem allows at ``tol`` (bonded
        packings are statically indeterminate: permuting the contacts changes them
        as much).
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
        if not (rtol is None or rtol == "auto" or (isinstance(rtol, float) and 0.0 <= rtol < 1e-6)):
            raise SolverOptionError(f"CondensationCache rtol must be 'auto', None or a float in [0, 1e-6), "
                                    f"got {rtol!r}")
        self.rtol = rtol
        self._rtol = 0.0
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
        if rtol == "auto":
            rtol = None if clusters else 1e-13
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
        fa = _Factor(WFF, rank_tol)      # may raise _Singular
        used[key] = fa
        return fa, None

    def _end(self, used: dict, counts: dict) -> None:
        self._entries = used
        self.last = counts
        for k, v in counts.items():
            self.stats[k] += v


_NO_ROTATION = np.zeros((0, 2))


class _Singular(Exception):
    """A fragment whose scaled W_FF cannot be factorised (a zero diagonal)."""


_AR3 = np.arange(3, dtype=np.int64)


def _dofs(idx: np.ndarray) -> np.ndarray:
    """The 3 rows (n, t1, t2) of each contact of idx."""
    return (3 * np.asarray(idx, dtype=np.int64)[:, None] + _AR3).ravel()


@njit
def _row_columns(i, wptr, c0, fptr, ffrag, pe_ptr, pe_all, seen, cols):
    """The columns of row i of the condensed problem, once each, into cols[:n]; returns n.

    W's blocks of row i (c0[wptr[i]:wptr[i + 1]]), then the neighbours of every
    fragment row i touches (see :func:`_assemble_coarse`). ``seen`` (nE,) marks the
    columns met for row i (seen[c] == i): each row is taken once between two resets
    of ``seen`` to -1.
    """
    n = 0
    for k in range(wptr[i], wptr[i + 1]):
        c = c0[k]
        if seen[c] != i:
            seen[c] = i
            cols[n] = c
            n += 1
    for u in range(fptr[i], fptr[i + 1]):
        j = ffrag[u]
        for t in range(pe_ptr[j], pe_ptr[j + 1]):
            c = pe_all[t]
            if seen[c] != i:
                seen[c] = i
                cols[n] = c
                n += 1
    return n


@njit
def _assemble_coarse(nE, r0, c0, d0, pe_all, pe_ptr, S_all, s_ptr, Cg_all, qc):
    """Block CSR of S = W_EE - sum_F S_F, and q_c -= sum_F C_F^T g_F (in place).

    r0, c0, d0: W's blocks between contacts of E (positions in E, grouped by row).
    Fragment j: its neighbours pe_all[pe_ptr[j]:pe_ptr[j + 1]] (positions in E, e_j
    of them), S_j = C^T C row-major in S_all[s_ptr[j]:s_ptr[j + 1]] (3 e_j x 3 e_j),
    C^T g in Cg_all[3 pe_ptr[j]:3 pe_ptr[j + 1]]. Duplicates are summed W's block
    first, then the fragments in order. Returns (indptr, indices, data, diag): columns
    sorted in each row, diag the position of each row's diagonal block (-1: none).
    """
    nf = pe_ptr.shape[0] - 1
    # contact -> (fragment, local index)
    fptr = np.zeros(nE + 1, dtype=np.int64)
    for t in range(pe_all.shape[0]):
        fptr[pe_all[t] + 1] += 1
    for i in range(nE):
        fptr[i + 1] += fptr[i]
    fill = fptr[:-1].copy()
    ffrag = np.empty(pe_all.shape[0], dtype=np.int64)
    floc = np.empty(pe_all.shape[0], dtype=np.int64)
    for j in range(nf):
        for t in range(pe_ptr[j], pe_ptr[j + 1]):
            i = pe_all[t]
            ffrag[fill[i]] = j
            floc[fill[i]] = t - pe_ptr[j]
            fill[i] += 1
    wptr = np.zeros(nE + 1, dtype=np.int64)
    for k in range(r0.shape[0]):
        wptr[r0[k] + 1] += 1
    for i in range(nE):
        wptr[i + 1] += wptr[i]
    # pass 1: the number of columns of each row
    seen = np.full(nE, -1, dtype=np.int64)
    cols = np.empty(nE, dtype=np.int64)
    indptr = np.zeros(nE + 1, dtype=np.int64)
    for i in range(nE):
        indptr[i + 1] = indptr[i] + _row_columns(i, wptr, c0, fptr, ffrag, pe_ptr, pe_all, seen, cols)
    nb = indptr[nE]
    indices = np.empty(nb, dtype=np.int64)
    data = np.zeros((nb, 3, 3))
    diag = np.full(nE, -1, dtype=np.int64)
    pos = np.full(nE, -1, dtype=np.int64)
    seen[:] = -1
    for i in range(nE):
        s = indptr[i]
        n = _row_columns(i, wptr, c0, fptr, ffrag, pe_ptr, pe_all, seen, cols)
        indices[s:s + n] = cols[:n]
        indices[s:s + n].sort()
        for q in range(n):
            pos[indices[s + q]] = s + q
        if pos[i] >= 0:
            diag[i] = pos[i]
        for k in range(wptr[i], wptr[i + 1]):
            p = pos[c0[k]]
            for a in range(3):
                for b in range(3):
                    data[p, a, b] += d0[k, a, b]
        for u in range(fptr[i], fptr[i + 1]):
            j = ffrag[u]
            la = floc[u]
            e = pe_ptr[j + 1] - pe_ptr[j]
            n3 = 3 * e
            base = s_ptr[j]
            for lb in range(e):
                p = pos[pe_all[pe_ptr[j] + lb]]
                for a in range(3):
                    row = base + (3 * la + a) * n3 + 3 * lb
                    for b in range(3):
                        data[p, a, b] -= S_all[row + b]
            for a in range(3):
                qc[3 * i + a] -= Cg_all[3 * (pe_ptr[j] + la) + a]
        for q in range(n):
            pos[indices[s + q]] = -1
    return indptr, indices, data, diag


def _outside(m: int, frs: list, condensed: np.ndarray) -> np.ndarray:
    """E: the contacts (of m) outside the condensed fragments, in order."""
    inF = np.zeros(m, dtype=bool)
    for fr, on in zip(frs, condensed):
        if on:
            inF[fr.F] = True
    return np.flatnonzero(~inF)


def _coarse_problem(problem: ContactProblem, frs: list, condensed: np.ndarray):
    """The condensed problem on E (contacts outside the condensed fragments).

    Returns (E, coarse ContactProblem, internal (nE,) bool: contacts whose
    condensed diagonal block vanishes, i.e. that lie inside a condensed fragment).
    """
    from lcpgrain.problem import BlockStructure

    m = problem.m
    oi, ox, od, db, has = problem.split_blocks
    E = _outside(m, frs, condensed)
    nE = E.size
    if nE == 0:
        return E, None, np.zeros(0, dtype=bool)
    posE = np.full(m, -1, dtype=np.int64)
    posE[E] = np.arange(nE)
    r0_, c0_, d0_ = _outside_blocks(oi, ox, od, db, has, E, posE)
    qc = problem.q[_dofs(E)].copy()
    # each condensed fragment's S_F = C^T C and C^T g, written straight into flat buffers
    on = [fr for fr, c in zip(frs, condensed) if c and fr.E.size]
    sizes = np.array([fr.E.size for fr in on], dtype=np.int64)
    pe_ptr = np.zeros(sizes.size + 1, dtype=np.int64)
    np.cumsum(sizes, out=pe_ptr[1:])
    s_ptr = np.zeros(sizes.size + 1, dtype=np.int64)
    np.cumsum(9 * sizes * sizes, out=s_ptr[1:])
    pe_all = posE[np.concatenate([fr.E for fr in on])] if on else np.zeros(0, dtype=np.int64)
    S_all = np.empty(int(s_ptr[-1]))
    Cg_all = np.empty(3 * int(pe_ptr[-1]))
    for j, fr in enumerate(on):
        n3 = 3 * int(sizes[j])
        gram_into(fr.C, S_all[s_ptr[j]:s_ptr[j + 1]].reshape(n3, n3))
        Cg_all[3 * pe_ptr[j]:3 * pe_ptr[j + 1]] = tmatvec_nb(fr.C, fr.g)
    indptr, ucol, data, diag = _assemble_coarse(nE, r0_, c0_, d0_, pe_all, pe_ptr, S_all, s_ptr, Cg_all, qc)
    Wc = sp.bsr_matrix((data, ucol, indptr), shape=(3 * nE, 3 * nE)).tocsr()
    cohesion = None if problem.cohesion is None else problem.cohesion[E]
    coarse = ContactProblem(Wc, qc, problem.mu[E], cohesion, None if problem.ids is None else problem.ids[E],
                            source=problem.source)
    # the block structure is known: seed the cached property (saves a BSR conversion)
    coarse.__dict__["blocks"] = BlockStructure(indptr, ucol, data, diag)
    # internal contacts: the condensed diagonal block vanishes against W's
    Wdiag = np.abs(db[E]).reshape(nE, 9).max(axis=1) if nE else np.zeros(0)
    Sdiag = np.zeros(nE)
    ok = diag >= 0
    Sdiag[ok] = np.abs(data[diag[ok]]).reshape(-1, 9).max(axis=1)
    internal = Sdiag <= 1e-9 * Wdiag
    return E, coarse, internal


@njit
def _cluster_slots(node, G, X, Ec, new, clus, d, R, minv, Iinv, out_node, out_G, out_X):
    """The slots of the contacts Ec in the clusters' dofs (see :func:`_cluster_form`).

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
    """The condensed fragments as rigid clusters (see :func:`_clusters`)."""

    __slots__ = ("form", "clus", "d", "minv", "Iinv", "nc")

    def __init__(self, form, clus, d, minv, Iinv, nc):
        self.form, self.clus, self.d, self.minv, self.Iinv, self.nc = form, clus, d, minv, Iinv, nc

    def slots(self, Ec: np.ndarray):
        """The :class:`BodyForm` of the contacts Ec in the clusters' dofs (nodes: the clusters,
        then the other nodes Ec touches, in their order)."""
        from lcpgrain.problem import BodyForm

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
        return BodyForm(out_node, out_G, out_X)


def _matches(problem: ContactProblem) -> bool:
    """Whether the problem's body form has W's diagonal blocks (relative 1e-8 of each block's largest entry)."""
    form = problem.body_form
    if form is None or form.rigid is None or "split_blocks" not in problem.__dict__:
        return False
    db = problem.split_blocks[3]
    scale = np.abs(db).reshape(-1, 9).max(axis=1)
    return bool(np.all(np.abs(form.diagonal() - db).reshape(-1, 9).max(axis=1) <= 1e-8 * scale))


def _rigid_groups(node: np.ndarray, groups: list) -> list:
    """The fragments split at their partly broken faces: rigid pieces for the clusters.

    A bond face holds its two tetrahedra together rigidly while it keeps its 3
    points (3 non-collinear points fix the relative motion); with 1 or 2 left it is
    a hinge, and a grain with such a face is no rigid body (rank of W_FF 6 n - 7 or
    less). Here each group is split into the pieces its full faces (3 or more points
    between a pair of tetrahedra) hold together; the points of a partly broken face
    stay in their piece when both tetrahedra are in it (the grain is still rigid),
    else (a hinge between two pieces) they are left to the condensed problem as
    cohesive contacts. At
    40 grains breaking under 50-250 kPa (the demo's oedometer, 70 of 170 solves
    with a hinge) releasing a hinged grain whole left 37 steps unconverged against
    9 condensing it exactly on S's rows; see the module docstring for the figures
    of this split.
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


def _clusters(form, frs, condensed):
    """(clusters, non-rigid): each condensed fragment as one rigid cluster (mass, centroid,
    world inertia about it), and the condensed fragments left out because their bonds do
    not hold them rigid (rank of W_FF < 6 n - 6: a hinge, as partial breakage leaves:
    one of 850 grains at 2.4 % strain of the oedometer); the caller releases those.

    (None, []) when ``form`` is None or has no placement, or a fragment's bodies are
    not bodies of the form (or belong to two fragments); the condensed problem is then
    built from S's rows (:func:`_coarse_problem`).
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


def _body_problem(bf, q, mu, c, ids, source) -> ContactProblem:
    """The ContactProblem of a body form: W assembled from it (every node with 6 columns)."""
    from lcpgrain.dynamics import _assembly_kernels as _K

    m = bf.m
    indptr, indices = _K._delassus_pattern(bf.node, bf.n_nodes)
    nb = indices.size
    off_indptr = np.empty(m + 1, dtype=np.int64)
    off_indices = np.empty(nb - m, dtype=np.int64)
    off_data = np.empty((nb - m, 3, 3))
    dblocks = np.empty((m, 3, 3))
    w_indptr = np.empty(3 * m + 1, dtype=np.int64)
    w_indices = np.empty(9 * nb, dtype=np.int64)
    w_data = np.empty(9 * nb)
    _K._delassus_fill(bf.node, bf.G, bf.X, bf.n_nodes, indptr, indices, off_indptr, off_indices, off_data, dblocks,
                      w_indptr, w_indices, w_data)
    W = sp.csr_matrix((w_data, w_indices, w_indptr), shape=(3 * m, 3 * m))
    W.has_canonical_format = True
    P = ContactProblem(W, q, mu, c, ids, source=source)
    P.__dict__["split_blocks"] = (off_indptr, off_indices, off_data, dblocks, np.ones(m, dtype=bool))
    P.attach_body_form(bf)
    return P


def _coarse_from_clusters(problem: ContactProblem, frs: list, condensed: np.ndarray, cl: _Clusters,
                          q_rel: float | None = None):
    """:func:`_coarse_problem` with the rigid clusters' W: (E, coarse ContactProblem, internal, merge).

    W_EE - sum_F C_F^T C_F is, exactly, the Delassus operator of the contacts E on
    the rigid clusters (module docstring, step 3): it is assembled here from the
    clusters' body form (:meth:`_Clusters.slots`), which the problem then carries;
    only q_c = q_E - sum_F C_F^T g_F comes from the fragments' factors. ``internal``:
    the contacts of E whose two bodies are in one cluster (topology, not round-off).
    With ``q_rel`` the duplicates are merged first (:func:`_merge_duplicates`' test,
    on the factors: :func:`_body_duplicate_pairs`) and only the merged problem is
    assembled: ``coarse`` is then ``merge.problem`` (merge None when nothing merges).
    """
    m = problem.m
    E = _outside(m, frs, condensed)
    nE = E.size
    if nE == 0:
        return E, None, np.zeros(0, dtype=bool), None
    node = cl.form.node[E]
    ca = np.where(node >= 0, cl.clus[np.maximum(node, 0)], -1)
    internal = (ca[:, 0] >= 0) & (ca[:, 0] == ca[:, 1])
    posE = np.full(m, -1, dtype=np.int64)
    posE[E] = np.arange(nE)
    qc = problem.q[_dofs(E)].copy()
    for fr, on in zip(frs, condensed):
        if on and fr.E.size:
            qc[_dofs(posE[fr.E])] -= tmatvec_nb(fr.C, fr.g)
    bf = cl.slots(E)
    mu = problem.mu[E]
    c = problem.c[E]
    ids = None if problem.ids is None else problem.ids[E]
    cohesion = None if problem.cohesion is None else c
    merge = None
    if q_rel is not None and not internal.any():
        a, b = _body_duplicate_pairs(bf.node, bf.G, bf.X, mu, c, qc, q_rel * _fixed.norm(qc))
        if a.size:
            group, count, reps = _groups(a, b, nE)
            merged = _body_problem(bf.take(reps), qc[_dofs(reps)], mu[reps],
                                   None if cohesion is None else cohesion[reps], None if ids is None else ids[reps],
                                   problem.source)
            merge = _Merge(merged, group, count)
            return E, merged, internal, merge
    return E, _body_problem(bf, qc, mu, cohesion, ids, problem.source), internal, merge


class _Merge:
    """Duplicate contacts of a condensed problem merged into one (see :func:`_merge_duplicates`).

    Attributes
    ----------
    problem : ContactProblem
        The merged problem (one contact per group).
    group : (nE,) int64
        The merged contact of each contact of E.
    count : (ng,) float
        Contacts per group.
    """

    __slots__ = ("problem", "group", "count")

    def __init__(self, problem, group, count):
        self.problem = problem
        self.group = group
        self.count = count

    def gather(self, rE: np.ndarray) -> np.ndarray:
        """Total reaction of each group (3 ng,)."""
        R = np.zeros((self.count.size, 3))
        np.add.at(R, self.group, rE.reshape(-1, 3))
        return R.reshape(-1)

    def scatter(self, R: np.ndarray) -> np.ndarray:
        """Each contact gets its group's reaction / count (3 nE,)."""
        return (R.reshape(-1, 3)[self.group] / self.count[self.group, None]).reshape(-1)


@njit
def _duplicate_pairs(indptr, indices, data, diag, mu, c, q, q_abs):
    """The pairs a < b of :func:`_merge_duplicates`'s test, as two (k,) int64 arrays.

    A stored block (a, b), a < b, with both diagonal blocks present, mu_a = mu_b,
    c_a = c_b = 0, max |S_aa + S_bb - S_ab - S_ab^T| <= 1e-10 max(max |S_aa|, max |S_bb|)
    and max |q_a - q_b| <= q_abs.
    """
    m = indptr.shape[0] - 1
    ra = np.empty(indices.shape[0], dtype=np.int64)
    rb = np.empty(indices.shape[0], dtype=np.int64)
    n = 0
    for a in range(m):
        da = diag[a]
        if da < 0 or c[a] != 0.0:
            continue
        for k in range(indptr[a], indptr[a + 1]):
            b = indices[k]
            if b <= a or mu[a] != mu[b] or c[b] != 0.0 or diag[b] < 0:
                continue
            db = diag[b]
            dq = 0.0
            for i in range(3):
                dq = max(dq, abs(q[3 * a + i] - q[3 * b + i]))
            if dq > q_abs:
                continue
            sc = 0.0
            e = 0.0
            for i in range(3):
                for j in range(3):
                    sc = max(sc, abs(data[da, i, j]), abs(data[db, i, j]))
                    e = max(e, abs(data[da, i, j] + data[db, i, j] - data[k, i, j] - data[k, j, i]))
            if e <= 1e-10 * sc:
                ra[n] = a
                rb[n] = b
                n += 1
    return ra[:n].copy(), rb[:n].copy()


def _groups(a: np.ndarray, b: np.ndarray, m: int):
    """(group (m,), count (ng,), reps (ng,)): the connected components of the pairs (a, b) over
    m contacts, numbered by their first member (merged contacts keep the order), and that member."""
    G = sp.csr_matrix((np.ones(a.size), (a, b)), shape=(m, m))
    _, lab = connected_components(G, directed=False)
    first = np.full(lab.max() + 1, m, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(m, dtype=np.int64))
    reps = np.sort(first)
    order = np.argsort(first)
    relabel = np.empty_like(order)
    relabel[order] = np.arange(order.size)
    group = relabel[lab]
    return group, np.bincount(group).astype(np.float64), reps


@njit(inline="always")
def _gx_max(node, G, X, a, b, w):
    """max |sum_s (G_a,s - w G_b,s)(X_a,s - w X_b,s)^T| over the 3x3 entries (slots of a's nodes)."""
    e = 0.0
    for i in range(3):
        for l in range(3):
            acc = 0.0
            for s in range(2):
                if node[a, s] >= 0:
                    for j in range(6):
                        acc += (G[a, s, i, j] - w * G[b, s, i, j]) * (X[a, s, l, j] - w * X[b, s, l, j])
            e = max(e, abs(acc))
    return e


@njit
def _body_duplicate_pairs(node, G, X, mu, c, q, q_abs):
    """:func:`_duplicate_pairs`' test in the body form: contacts a < b on the same two nodes with
    max |sum_s (G_a,s - G_b,s)(X_a,s - X_b,s)^T| (= S_aa + S_bb - S_ab - S_ab^T) <= 1e-10 max of
    their diagonal blocks, mu_a = mu_b, no cohesion, max |q_a - q_b| <= q_abs. Two (k,) int64 arrays."""
    m = node.shape[0]
    key = np.empty(m, dtype=np.int64)
    big = np.int64(node.max() + 2) if m else np.int64(1)
    for a in range(m):
        key[a] = node[a, 0] * big + (node[a, 1] + 1)
    order = np.argsort(key, kind="mergesort")
    diag = np.zeros(m)
    for a in range(m):
        diag[a] = _gx_max(node, G, X, a, a, 0.0)
    ra = []
    rb = []
    i0 = 0
    while i0 < m:
        i1 = i0 + 1
        while i1 < m and key[order[i1]] == key[order[i0]]:
            i1 += 1
        for x in range(i0, i1):
            for y in range(x + 1, i1):
                a = min(order[x], order[y])
                b = max(order[x], order[y])
                if c[a] != 0.0 or c[b] != 0.0 or mu[a] != mu[b]:
                    continue
                dq = 0.0
                for i in range(3):
                    dq = max(dq, abs(q[3 * a + i] - q[3 * b + i]))
                if dq > q_abs:
                    continue
                if _gx_max(node, G, X, a, b, 1.0) <= 1e-10 * max(diag[a], diag[b]):
                    ra.append(a)
                    rb.append(b)
        i0 = i1
    A = np.empty(len(ra), dtype=np.int64)
    B = np.empty(len(rb), dtype=np.int64)
    for k in range(len(ra)):
        A[k] = ra[k]
        B[k] = rb[k]
    return A, B


def _merge_duplicates(coarse: ContactProblem, q_rel: float) -> _Merge | None:
    """Merge the contacts of the condensed problem that are the same constraint.

    Condensation makes exact duplicates: a hull vertex of a grain is a vertex of
    several of its tetrahedra, and each gives its own contact point at the same
    place with the same frame; once the grain is rigid, these rows of S are equal.
    Measured on a 10k-contact sample: 3,300 such pairs among 1,977 contacts,
    merged into 474 contacts with 1/17 of the blocks; NSGS then needs up to twice
    the sweeps but each is 10x cheaper (time to 1e-4..1e-5 divided by 1.5-5).
    Contacts a, b are merged when

        ||S_aa + S_bb - S_ab - S_ab^T|| <= 1e-10 max(||S_aa||, ||S_bb||)

    (that is (G_a - G_b)^T M^-1 (G_a - G_b) = 0: the same rows of the rigid-body
    Jacobian), ||q_a - q_b|| <= q_rel ||q||, mu_a = mu_b and no cohesion on either.
    The group's total reaction is the unknown of the merged contact; it is shared
    evenly among the group (every share satisfies the law when the total does: the
    same u, the same cone). Returns None when nothing merges.
    """
    from lcpgrain.problem import BlockStructure

    B = coarse.blocks
    m = coarse.m
    a, b = _duplicate_pairs(B.indptr, B.indices, B.data, B.diag, coarse.mu, coarse.c, coarse.q,
                            q_rel * _fixed.norm(coarse.q))
    if a.size == 0:
        return None
    rows = np.repeat(np.arange(m, dtype=np.int64), np.diff(B.indptr))
    group, count, reps = _groups(a, b, m)
    isrep = np.zeros(m, dtype=bool)
    isrep[reps] = True
    keep = isrep[rows] & isrep[B.indices]
    pos = np.full(m, -1, dtype=np.int64)
    pos[reps] = np.arange(reps.size)
    urow = pos[rows[keep]]
    ucol = pos[B.indices[keep]]
    data = np.ascontiguousarray(B.data[keep])
    ng = reps.size
    indptr = np.zeros(ng + 1, dtype=np.int64)
    np.cumsum(np.bincount(urow, minlength=ng), out=indptr[1:])
    W = sp.bsr_matrix((data, ucol, indptr), shape=(3 * ng, 3 * ng)).tocsr()
    d = _dofs(reps)
    merged = ContactProblem(W, coarse.q[d], coarse.mu[reps], None if coarse.cohesion is None else coarse.cohesion[reps],
                            None if coarse.ids is None else coarse.ids[reps], source=coarse.source)
    diag = np.full(ng, -1, dtype=np.int64)
    on = np.flatnonzero(urow == ucol)
    diag[urow[on]] = on
    merged.__dict__["blocks"] = BlockStructure(indptr, ucol, data, diag)
    return _Merge(merged, group, count)


def _norms(problem: ContactProblem, r: np.ndarray, u: np.ndarray) -> float:
    """The normaliser of the fc3d error, max(||q||, ||r + c e_n||, ||u||)."""
    rt = r.copy()
    rt[0::3] += problem.c
    return max(_fixed.norm(problem.q), _fixed.norm(rt), _fixed.norm(u))


def _fix_fragment(problem: ContactProblem, fr: _Fragment, r: np.ndarray, target: float, sweeps: int):
    """NSGS on the fragment's own bond problem, r_E frozen; (r_F, ok).

    ok: the fragment's residual AND its velocities (it must stay rigid for the
    condensation to hold) are below ``target`` (absolute), or below 10 times the
    fragment's range defect when that is larger (a rigid fragment cannot do better:
    the fragment is kept, the tolerance is out of the condensation's reach).
    """
    from lcpgrain.solvers.nsgs import solve_nsgs

    d = fr.dofs
    Wd = problem.W[d]
    qF = problem.q[d] + Wd[:, fr.dofs_E] @ r[fr.dofs_E]
    sub = ContactProblem(Wd[:, d], qF, problem.mu[fr.F], problem.c[fr.F])
    rF = r[d].copy()
    uF = sub.velocity(rF)
    scale = _norms(sub, rF, uF)
    res = solve_nsgs(sub, tol=max(target / max(scale, 1e-300), 1e-15), max_iter=int(sweeps), r0=rF,
                     time_limit=None, history=False)
    e = _fixed.norm(natural_map(sub, res.r, res.u))
    bound = max(target, 10.0 * fr.range_defect)
    ok = e <= bound and _fixed.norm(res.u) <= bound
    return res.r, ok, res.iterations


def solve_condensed(problem: ContactProblem, *, tol: float, max_iter: int | None, r0: np.ndarray | None,
                    time_limit: float | None, history: bool, **options):
    """Rigid-fragment condensation, coarse solve, recovery (see the module docstring).

    Runs with BLAS on one thread (``threadpoolctl``): the condensation factors
    thousands of small dense blocks (W_FF of about 160 x 160), on which a
    multithreaded BLAS only oversubscribes the cores. Measured on an engine step
    of 9,712 contacts on the loaded 2-core machine: 27-35 ms per block with
    OpenBLAS's 2 threads against 0.5 ms with one, 4.3 s against 0.16 s per solve
    (``benchmarks/engine.py --parts b --solver auto``).

    Parameters
    ----------
    problem : ContactProblem
    tol, max_iter, r0, time_limit, history
        See :func:`lcpgrain.solve`; ``max_iter`` caps the coarse iterations summed
        over the rounds (default ``rounds * coarse_iter``).
    **options
        See :class:`Options`.

    Returns
    -------
    SolveResult
        ``iterations``: coarse iterations (sweeps for NSGS) over all rounds, plus the
        polishing sweeps. ``history``: the whole problem's error at the start and
        after every round. ``info``: ``fragments``, ``released``, ``rounds`` (per
        round: coarse contacts, coarse tol, status, iterations, error after the round),
        ``fragment_fixes`` (NSGS runs on single fragments), ``range_defect`` (largest
        ||u_F|| the recovery leaves, m/s), ``times`` (s: condense = factor + build, coarse,
        recover, fix; fragments: the grouping, W's block view included when it was
        not built yet; factor: the fragments' condensations; build: the condensed
        problem and its merge), ``cache`` (with option ``cache``: this call's counts,
        :attr:`CondensationCache.stats`).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _solve_condensed(problem, tol=tol, max_iter=max_iter, r0=r0, time_limit=time_limit, history=history,
                                **options)


def _condense(problem: ContactProblem, groups, rank_tol: float = _RANK_TOL,
              max_fragment: int | None = None, cache: "CondensationCache | None" = None, tol: float = 1e-8,
              clusters: bool = False):
    """(fragments, condensed (k,) bool): a :class:`_Fragment` per group.

    A group larger than ``max_fragment`` points (None: no limit), or whose W_FF
    cannot be factorised, is left uncondensed (None in the list, False in the mask).
    With a ``cache`` (and unique ``problem.ids``) the factors come from it where
    W_FF allows (:class:`CondensationCache`, its ``last`` counts this call; ``tol``:
    the solve's, for the cache's reuse tolerance; ``clusters``: the condensed problem
    will be assembled from the rigid clusters, for the cache's "auto"); each group is
    then taken in the order of its contacts' ids.
    """
    oi, ox, od, db = problem.split_blocks[:4]
    mark = np.full(problem.m, -1, dtype=np.int64)
    nmark = np.full(problem.m, -1, dtype=np.int64)
    ids = problem.ids
    if cache is not None and (ids is None or np.any(np.diff(np.sort(ids)) == 0)):
        cache.last = None
        cache = None
    if cache is not None:
        used = cache._begin(rank_tol, tol, clusters)
        counts = {"fragments": 0, "hits": 0, "rotated": 0, "misses": 0, "changed": 0}
    frs = []
    condensed = np.ones(len(groups), dtype=bool)
    for i, F in enumerate(groups):
        if max_fragment is not None and F.size > max_fragment:
            frs.append(None)
            condensed[i] = False
            continue
        key = None
        if cache is not None:
            kF = ids[F]
            o = np.argsort(kF)
            F = F[o]
            key = kF[o].tobytes()
        WFF, WFE, E = _gather(oi, ox, od, db, F, mark, nmark)
        try:
            if cache is None:
                fa, cs = _Factor(WFF, rank_tol), None
            else:
                fa, cs = cache._factor(key, WFF, rank_tol, used, counts)
            frs.append(_Fragment(F, fa, WFE, E, problem.q[_dofs(F)], cs))
        except _Singular:
            frs.append(None)
            condensed[i] = False
    if cache is not None:
        cache._end(used, counts)
    return frs, condensed


def _solve_condensed(problem: ContactProblem, *, tol: float, max_iter: int | None, r0: np.ndarray | None,
                     time_limit: float | None, history: bool, **options):
    from lcpgrain.solvers import _load

    opt = make_options(Options, "condensed", options)
    t0 = time.perf_counter()
    m = problem.m
    r = np.zeros(3 * m) if r0 is None else np.array(r0, dtype=np.float64).reshape(-1)
    budget = opt.rounds * opt.coarse_iter if max_iter is None else int(max_iter)
    coarse_fn = _load(opt.coarse)
    # the condensed problem's auto: NSGS gets the whole sweep budget (no early switch on
    # a predicted rate: Newton on a condensed 10k-contact problem costs 0.1-0.3 s a step),
    # with Anderson memory coarse_anderson (see Options). Its restarts (comparisons of
    # residual norms) let rounding-level changes of W, such as the cache's, pick another
    # solution of a hyperstatic condensed problem: the reactions differ (25 % at a plate
    # contact of tests/test_condensation_cache.py's column), the velocities do not (1e-10)
    coarse_kw = ({"bonded": "nsgs", "nsgs_sweeps": opt.coarse_iter, "stall_sweeps": opt.coarse_stall, "predict_sweeps": 0,
                  "anderson": int(opt.coarse_anderson)} if opt.coarse == "auto" else {})

    def left():
        return None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-3)

    tg = time.perf_counter()
    groups = fragments(problem)
    tg = time.perf_counter() - tg
    if not groups:  # nothing to condense: the coarse method, with its options, on the whole problem
        res = coarse_fn(problem, tol=tol, max_iter=max_iter, r0=r0, time_limit=time_limit, history=history,
                        **coarse_kw)
        res.info = {"fragments": 0, "coarse": res.method, "coarse_info": res.info}
        res.method = "condensed"
        return res

    times = {"condense": 0.0, "coarse": 0.0, "recover": 0.0, "fix": 0.0, "fragments": tg, "factor": 0.0,
             "build": 0.0}
    # the clusters' W is built from the problem's body form: only if it has W's diagonal
    tc = time.perf_counter()
    body_ok = opt.body_form and _matches(problem)
    if body_ok:
        groups = _rigid_groups(problem.body_form.node, groups)
    times["build"] += time.perf_counter() - tc
    tc = time.perf_counter()
    frs, condensed = _condense(problem, groups, opt.rank_tol, opt.max_fragment, opt.cache, tol, body_ok)
    cache_counts = None if opt.cache is None else opt.cache.last
    neighbours = {}
    for i, fr in enumerate(frs):
        if fr is not None:
            for e in fr.E.tolist():
                neighbours.setdefault(e, []).append(i)
    times["factor"] = time.perf_counter() - tc
    times["condense"] += times["factor"]

    u = problem.velocity(r)
    err, err_q = fc3d_error(problem, r, u)
    hist = [(time.perf_counter() - t0, err)] if history else []
    best = (err, err_q, r.copy(), u.copy())
    rounds_info = []
    n_fix = 0
    used = 0
    body_used = False
    non_rigid = 0
    status = None
    tol_c = None
    coarse = None
    merge = None
    solved = None     # the problem the coarse method gets: the condensed one, merged
    E = None
    rebuild = True
    for rnd in range(opt.rounds):
        if err <= tol:
            status = "converged"
            break
        if used >= budget:
            status = "max_iter"
            break
        if time_limit is not None and time.perf_counter() - t0 >= time_limit:
            status = "time_limit"
            break
        tc = time.perf_counter()
        if rebuild:
            while True:
                cl = None
                if body_ok:
                    # a fragment that is not rigid is no cluster: its bonds join E (as a released one's)
                    cl, bad = _clusters(problem.body_form, frs, condensed)
                    if bad:
                        condensed[bad] = False
                        non_rigid += len(bad)
                q_rel = min(1e-8, 0.01 * tol) if opt.merge else None
                if cl is None:
                    E, coarse, internal = _coarse_problem(problem, frs, condensed)
                    merge = None
                else:   # merged already, if anything merges
                    E, coarse, internal, merge = _coarse_from_clusters(problem, frs, condensed, cl, q_rel)
                hit = {i for e in E[internal].tolist() for i in neighbours.get(e, []) if condensed[i]}
                if not hit:
                    break
                condensed[sorted(hit)] = False
            body_used = cl is not None
            if cl is None and q_rel is not None and coarse is not None:
                merge = _merge_duplicates(coarse, q_rel)
            solved = merge.problem if merge is not None else coarse
            rebuild = False
            tol_c = None
        dE = _dofs(E)
        times["build"] += time.perf_counter() - tc
        times["condense"] += time.perf_counter() - tc
        if tol_c is None:  # the coarse tolerance from the ratio of the two normalisations
            rE = r[dE] if merge is None else merge.gather(r[dE])
            uE = solved.velocity(rE) if E.size else np.zeros(0)
            tol_c = 0.7 * tol * _norms(problem, r, u) / max(_norms(solved, rE, uE), 1e-300) if E.size else tol
        tc = time.perf_counter()
        if E.size:
            kw = coarse_kw
            if opt.coarse == "auto":
                check = opt.coarse_fallback_check
                kw = {**coarse_kw, "fallback_check": int(check if check is not None else
                                                         (5 if solved.m >= _BIG_COARSE else 50))}
            cres = coarse_fn(solved, tol=min(float(tol_c), 1.0), max_iter=int(min(opt.coarse_iter, budget - used)),
                             r0=r[dE] if merge is None else merge.gather(r[dE]), time_limit=left(), history=False,
                             **kw)
            r[dE] = cres.r if merge is None else merge.scatter(cres.r)
            used += cres.iterations
            c_status, c_iter, c_err = cres.status, cres.iterations, cres.error
        else:
            c_status, c_iter, c_err = "converged", 0, 0.0
        times["coarse"] += time.perf_counter() - tc
        tc = time.perf_counter()
        for fr, on in zip(frs, condensed):
            if on:
                r[fr.dofs] = fr.recover(r[fr.dofs_E])
        u = problem.velocity(r)
        err, err_q = fc3d_error(problem, r, u)
        times["recover"] += time.perf_counter() - tc
        released = 0
        fixed = 0
        if err > tol:
            # where is the residual? fragments with large bond residuals get their own solve
            tc = time.perf_counter()
            A = tol * _norms(problem, r, u)
            e = natural_map(problem, r, u)
            onF = [i for i, fr in enumerate(frs) if condensed[i]]
            eF = np.array([float(np.sum(e[frs[i].F] ** 2)) for i in onF])
            order = np.argsort(-eF, kind="stable")
            rest = float(eF.sum())
            eE2 = float(np.sum(e ** 2)) - rest
            # the bonds get their own solves only where they, not E, hold the error up
            floor = max((0.5 * A) ** 2, 0.25 * eE2)
            flagged = []
            for j in order:
                if rest <= floor or eF[j] == 0.0:
                    break
                flagged.append(onF[j])
                rest -= eF[j]
            if flagged:
                target = 0.5 * A / math.sqrt(len(flagged))
                for i in flagged:
                    rF, ok, _ = _fix_fragment(problem, frs[i], r, target, opt.fragment_sweeps)
                    n_fix += 1
                    if ok:
                        r[frs[i].dofs] = rF
                        fixed += 1
                    else:
                        condensed[i] = False
                        released += 1
                u = problem.velocity(r)
                err, err_q = fc3d_error(problem, r, u)
            times["fix"] += time.perf_counter() - tc
        if history:
            hist.append((time.perf_counter() - t0, err))
        if err < best[0]:
            best = (err, err_q, r.copy(), u.copy())
        rounds_info.append({"coarse_contacts": int(E.size),
                            "merged_contacts": int(E.size if merge is None else merge.count.size), "coarse_tol": float(tol_c), "coarse_status": c_status,
                            "coarse_iterations": int(c_iter), "coarse_error": float(c_err), "fixed": fixed,
                            "released": released, "error": float(err)})
        if err <= tol:
            status = "converged"
            break
        if released:
            rebuild = True
            continue
        if c_status != "converged":
            status = "stalled" if c_status in ("stalled", "max_iter") else c_status
            break
        tol_c *= max(opt.tighten, 0.5 * tol / err)
    if status is None:
        status = "converged" if err <= tol else "max_iter"
    err, err_q, r, u = best
    polish = 0
    if err > tol and opt.polish_sweeps > 0 and (time_limit is None or time.perf_counter() - t0 < time_limit):
        from lcpgrain.solvers.nsgs import solve_nsgs

        pres = solve_nsgs(problem, tol=tol, max_iter=opt.polish_sweeps, r0=r, time_limit=left(), history=False)
        polish = pres.iterations
        if pres.error < err:
            err, err_q, r, u = pres.error, pres.error_q, pres.r, pres.u
            status = pres.status
        if history:
            hist.append((time.perf_counter() - t0, err))
    info = {"fragments": len(frs), "condensed": int(condensed.sum()), "released": int((~condensed).sum()),
            "rounds": rounds_info, "fragment_fixes": n_fix, "polish_sweeps": polish, "coarse": opt.coarse,
            "range_defect": max((fr.range_defect for fr in frs if fr is not None), default=0.0),
            "times": times, "body_form": body_used, "non_rigid": non_rigid}
    if cache_counts is not None:
        info["cache"] = cache_counts
    return finish(problem, r, tol=tol, iterations=used + polish, status=status, t0=t0, history=hist,
                  method="condensed", info=info, u=u, errors=(err, err_q))
