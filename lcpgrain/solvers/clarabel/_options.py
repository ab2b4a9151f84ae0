"""Options of ``method="clarabel"``, the inner tolerances, the Clarabel settings, the choice of form."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

import clarabel

from lcpgrain.problem import GlobalContactProblem
from lcpgrain.solvers import SolverOptionError, check_option_types


@dataclass(frozen=True)
class Options:
    """Options of ``method="clarabel"`` (frozen; checked on construction).

    Attributes
    ----------
    form : str
        "auto" (global for a GlobalContactProblem whose condensed W would be much
        denser than M and H, see ``global_ratio``), "local" or "global" (a global
        form needs a GlobalContactProblem, or a local problem whose body form has its
        node masses: :meth:`lcpgrain.problem.GlobalContactProblem.from_body_form`).
    global_ratio : float
        "auto" picks the global form when nnz(W) > global_ratio * (nnz(M) + nnz(H)).
    tol_gap_abs, tol_gap_rel, tol_feas : float or None
        Clarabel's stopping tolerances for each SOCP (on the scaled problem). None (default):
        :func:`inner_tolerance` of the target, 10 tol^2 within [1e-13, 1e-10]. When Clarabel
        fails at them (InsufficientProgress, NumericalError) they are loosened 10x for good, up
        to 1e-8; an "AlmostSolved" step is compared with the 10x looser solve and the smaller
        fc3d error kept (``info["clarabel_retries"]``).
    tol_ktratio : float
        Clarabel's kappa/tau ratio tolerance.
    inner_max_iter : int
        Clarabel interior-point iterations per SOCP.
    scale : bool
        Scale the data to O(1) (see :mod:`lcpgrain.solvers.clarabel`). Off only to study its effect.
    relax : float
        s <- (1 - relax) s + relax mu ||u_t||, in (0, 1].
    accel : str
        "anderson" (safeguarded Anderson acceleration of the outer fixed point, see
        :class:`~lcpgrain.solvers.clarabel.Anderson`) or "none" (the plain relaxed fixed point of Acary et al. 2011).
    anderson_depth : int
        Number of previous outer steps Anderson combines.
    stall_steps : int
        Stop ("stalled") after ``stall_steps`` outer steps in which the error did not fall
        below ``stall_factor`` times its best value. Before that, when the best error is still
        above :data:`STALL_FLOOR`, Anderson is switched off (if its steps were being rejected),
        else the relaxation halved (down to 0.25), each time for ``stall_steps`` more steps.
    stall_factor : float
        See ``stall_steps``.
    s_tol : float
        Stop ("stalled") when the outer iterate changes by less than this (relative): s is then
        a fixed point and the error what the SOCP solves can give.
    skew : str
        "fixed_point" (move W's skew part into the outer iteration) or "ignore".
    direct_solve_method : str
        Clarabel's linear solver ("auto", "qdldl", "faer").
    max_threads : int
        Clarabel's thread count (0: its default).
    verbose : bool
        Clarabel's own printout.
    """

    form: str = "auto"
    global_ratio: float = 2.0
    tol_gap_abs: float | None = None
    tol_gap_rel: float | None = None
    tol_feas: float | None = None
    tol_ktratio: float = 1e-8
    inner_max_iter: int = 200
    scale: bool = True
    relax: float = 1.0
    accel: str = "anderson"
    anderson_depth: int = 5
    stall_steps: int = 15
    stall_factor: float = 0.9
    s_tol: float = 1e-9
    skew: str = "fixed_point"
    direct_solve_method: str = "auto"
    max_threads: int = 0
    verbose: bool = False

    def __post_init__(self):
        check_option_types(self, "clarabel")
        if self.form not in ("auto", "local", "global"):
            raise SolverOptionError(f"option form must be 'auto', 'local' or 'global', got {self.form!r}")
        if self.skew not in ("fixed_point", "ignore"):
            raise SolverOptionError(f"option skew must be 'fixed_point' or 'ignore', got {self.skew!r}")
        if self.accel not in ("anderson", "none"):
            raise SolverOptionError(f"option accel must be 'anderson' or 'none', got {self.accel!r}")
        if not 0.0 < self.relax <= 1.0:
            raise SolverOptionError(f"option relax must be in (0, 1], got {self.relax!r}")
        for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v > 0):
                raise SolverOptionError(f"option {name} must be a positive number or None, got {v!r}")
        for name in ("tol_ktratio", "global_ratio", "stall_factor", "s_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise SolverOptionError(f"option {name} must be a positive number, got {v!r}")
        if not self.direct_solve_method:
            raise SolverOptionError("option direct_solve_method must name a Clarabel KKT solver (\"auto\", "
                                    "\"qdldl\", ...; Clarabel checks the name), got ''")
        if self.max_threads < 0:
            raise SolverOptionError(f"option max_threads must be >= 0 (0: Clarabel's choice), got {self.max_threads!r}")
        for name in ("inner_max_iter", "stall_steps", "anderson_depth"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= (0 if name == "anderson_depth" else 1)):
                raise SolverOptionError(f"option {name} must be a positive integer, got {v!r}")


def inner_tolerance(tol: float) -> float:
    """Default Clarabel gap/feasibility tolerance for a target ``tol`` on the fc3d error.

    10 tol^2, within [1e-13, 1e-10]: an interior point is accurate to about sqrt(gap) on
    sliding contacts (the direction of r_t is fixed by a complementarity product). Why these
    bounds: docs/tuning.md, "Clarabel".
    """
    return float(min(1e-10, max(1e-13, 10.0 * float(tol) ** 2)))


#: a stall with a best error above this is taken for a non-contracting outer map (the SOCP
#: floor is 1e-8..1e-6): the relaxation is halved, down to 0.25, instead of stopping
STALL_FLOOR = 1e-6

#: default outer steps (SOCP solves) when max_iter is None
MAX_OUTER = 100


def settings(opts: Options, deadline: float | None, loosen: float = 1.0):
    """Clarabel settings for ``opts``, its tolerances times ``loosen``, its time limit from ``deadline``."""
    st = clarabel.DefaultSettings()
    st.verbose = bool(opts.verbose)
    st.tol_gap_abs = float(opts.tol_gap_abs) * loosen
    st.tol_gap_rel = float(opts.tol_gap_rel) * loosen
    st.tol_feas = float(opts.tol_feas) * loosen
    st.tol_ktratio = float(opts.tol_ktratio) * min(loosen, 100.0)
    st.max_iter = int(opts.inner_max_iter)
    st.presolve_enable = False  # needed for data updates between outer steps
    st.input_sparse_dropzeros = False
    st.direct_solve_method = opts.direct_solve_method
    st.max_threads = int(opts.max_threads)
    if deadline is not None:
        st.time_limit = max(deadline - time.perf_counter(), 1e-3)
    return st


def nnz_condensed(problem: GlobalContactProblem) -> int:
    """Structural nnz of W = H^T M^-1 H (M^-1 is dense within each connected block of M)."""
    ncomp, labels = connected_components(problem.M, directed=False)
    Hp = problem.H.tocoo()
    G = sp.csr_matrix((np.ones(Hp.nnz), (labels[Hp.row], Hp.col)), shape=(ncomp, problem.H.shape[1]))
    G.data[:] = 1.0
    G.sum_duplicates()
    G.data[:] = 1.0
    return int((G.T @ G).nnz)


def _has_masses(problem) -> bool:
    """A local problem that carries W's factors with the nodes' masses (:meth:`GlobalContactProblem.from_body_form`)."""
    bf = getattr(problem, "body_form", None)
    return bf is not None and bf.minv is not None


def choose_form(problem, form: str = "auto", global_ratio: float = 2.0) -> tuple[str, str]:
    """Local or global SOCP for ``problem``, and why.

    Parameters
    ----------
    problem : ContactProblem or GlobalContactProblem
    form : str
        "auto", "local" or "global".
    global_ratio : float
        See :class:`Options`.

    Returns
    -------
    (form, reason) : (str, str)
    """
    if form == "global" and not isinstance(problem, GlobalContactProblem) and not _has_masses(problem):
        raise SolverOptionError("form='global' needs a GlobalContactProblem (M, H, f, w) or a local problem whose "
                                "body form has its node masses")
    if form != "auto":
        return form, "requested"
    if not isinstance(problem, GlobalContactProblem):
        return "local", "local problem"
    nw = nnz_condensed(problem)
    ng = problem.M.nnz + problem.H.nnz
    pick = "global" if nw > global_ratio * ng else "local"
    return pick, (f"structural nnz(W) {nw} vs nnz(M)+nnz(H) {ng} "
                  f"(ratio {nw / max(ng, 1):.2f}, threshold {global_ratio:g})")
