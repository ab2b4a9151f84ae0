"""The outer fixed point of ``method="clarabel"``: s <- mu ||u_t(r(s))||, Anderson-accelerated, one SOCP per step."""
from __future__ import annotations

import dataclasses
import time

import numpy as np

import clarabel

from lcpgrain.problem import ContactProblem, GlobalContactProblem
from lcpgrain.residual import EPS, fc3d_error
from lcpgrain.solvers import finish, options_from
from lcpgrain.solvers.clarabel._global_form import GlobalSOCP
from lcpgrain.solvers.clarabel._local_form import LocalSOCP
from lcpgrain.solvers.clarabel._options import (MAX_OUTER, STALL_FLOOR, Options, choose_form, inner_tolerance,
                                                settings)
from lcpgrain.verify import condensed_view

_OK = ("Solved", "AlmostSolved")
_INFEASIBLE = ("PrimalInfeasible", "DualInfeasible", "AlmostPrimalInfeasible", "AlmostDualInfeasible")


def outer_map(view, r: np.ndarray, u: np.ndarray, skew) -> np.ndarray:
    """The outer fixed-point map: d_n = mu ||u_t||, plus W_k r (skew part of W) if iterated."""
    d = np.zeros(3 * view.m)
    d[0::3] = view.mu * tangential_norm(u)
    if skew is not None:
        d += skew @ r
    return d


class Anderson:
    """Safeguarded Anderson acceleration (type II) of the outer fixed point x <- G(x).

    Walker & Ni (2011): x+ = x + b f - (dX + b dF) gamma, gamma = argmin ||f - dF gamma||,
    f = G(x) - x, b the relaxation, over the last ``depth`` differences. Safeguard (as in
    Zhang, O'Donoghue, Boyd 2020): an accelerated point is kept only if its residual ||f||
    is below that of the last kept point (the anchor); otherwise it is rejected, the memory
    restarts from the anchor and a plain relaxed step is taken from it. The caller also drops
    (:meth:`fallback`) a proposal that leaves the domain s >= 0 by much, and switches Anderson
    off (``depth = 0``, the plain relaxed fixed point) when the outer loop stalls after rejections.
    """

    def __init__(self, depth: int, relax: float):
        self.depth = int(depth)
        self.b = float(relax)
        self.X: list = []
        self.F: list = []
        self.anchor = None
        self.last_accelerated = False
        self.rejected = 0

    def fallback(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """Drop an accelerated proposal: restart the memory at x and take the plain step."""
        self.rejected += 1
        self.X, self.F = [x.copy()], [(gx - x).copy()]
        self.last_accelerated = False
        return x + self.b * (gx - x)

    def step(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """Next point from the point x just evaluated and its image gx = G(x)."""
        f = gx - x
        nf = float(np.linalg.norm(f))
        if self.depth == 0:
            return x + self.b * f
        if self.last_accelerated and self.anchor is not None and nf >= self.anchor[2]:
            xa, fa, _ = self.anchor
            self.rejected += 1
            self.X, self.F = [xa.copy()], [fa.copy()]
            self.last_accelerated = False
            return xa + self.b * fa
        self.anchor = (x.copy(), f.copy(), nf)
        self.X.append(x.copy())
        self.F.append(f.copy())
        if len(self.X) > self.depth + 1:
            self.X.pop(0)
            self.F.pop(0)
        plain = x + self.b * f
        if len(self.X) < 2:
            self.last_accelerated = False
            return plain
        dX = np.diff(np.array(self.X), axis=0).T
        dF = np.diff(np.array(self.F), axis=0).T
        gam, *_ = np.linalg.lstsq(dF, f, rcond=1e-10)
        out = x + self.b * f - (dX + self.b * dF) @ gam
        if not np.all(np.isfinite(out)):
            self.last_accelerated = False
            return plain
        self.last_accelerated = True
        return out


def tangential_norm(u: np.ndarray) -> np.ndarray:
    U = u.reshape(-1, 3)
    return np.hypot(U[:, 1], U[:, 2])


def solve_clarabel(problem, *, tol, max_iter, r0, time_limit, history, options=None, **kw):
    """Solve with the SOCP fixed point on s, each SOCP by Clarabel (``method="clarabel"``).

    Parameters
    ----------
    problem : ContactProblem or GlobalContactProblem
        A global problem is solved in the global form (never condensed) or condensed
        first, by ``form`` (see :class:`Options` and :func:`choose_form`).
    tol : float
        Target on the Siconos 4.4 fc3d error.
    max_iter : int or None
        Outer steps (one SOCP each); :data:`MAX_OUTER` if None.
    r0 : (3m,) array or None
        Warm start: s starts at mu ||u_t(r0)|| (else 0).
    time_limit : float or None
        Seconds; checked by a Clarabel termination callback at every interior-point iteration
        and between outer steps, the best iterate so far returned (status "time_limit"). The
        set-up and one interior-point iteration (a KKT factorisation) cannot be interrupted.
    history : bool
        Record (seconds since start, error) after every outer step.
    options : Options, optional
        The options as one object (not together with keywords).
    **kw
        See :class:`Options`.

    Returns
    -------
    SolveResult
        ``info`` holds: "form" and "form_reason", "stop_reason", "scale" (alpha, beta; h and
        ||W|| in the global form), "variables", "cones", "asymmetry", "outer" (per outer step:
        Clarabel's status and iterations, its solve time, the tolerance factor used, the error,
        the change of s), "clarabel_settings" (the inner tolerances used), "clarabel_iterations",
        "clarabel_retries", "anderson_rejected", "anderson_off_at", and for a non-symmetric W
        "error_symmetric_part" (error of r on W_s), "skew_residual" (||W_k r|| / max(||q||, ||r||,
        ||u||)) and "skew".
    """
    t0 = time.perf_counter()
    opts = options_from(Options, "clarabel", options, kw)
    inner = inner_tolerance(tol)
    unset = {name: inner for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas") if getattr(opts, name) is None}
    if unset:
        opts = dataclasses.replace(opts, **unset)
    deadline = None if time_limit is None else t0 + float(time_limit)
    max_outer = MAX_OUTER if max_iter is None else int(max_iter)
    form, reason = choose_form(problem, opts.form, opts.global_ratio)
    if form == "global":
        if not isinstance(problem, GlobalContactProblem):     # a local problem with its factors and masses
            problem = GlobalContactProblem.from_body_form(problem)
        view = condensed_view(problem)
        socp = GlobalSOCP(problem, view, opts)
        data = dict(P=socp.P, q=socp.g, A=socp.A, b=socp.rhs(np.zeros(problem.m)))
        local = None
    else:
        local = problem.to_local() if isinstance(problem, GlobalContactProblem) else problem
        view = local
        socp = LocalSOCP(local, opts)
        data = dict(P=socp.P, q=None, A=socp.A, b=socp.b)
    mu = view.mu
    skew = socp.Wk if (local is not None and opts.skew == "fixed_point") else None
    # skew="ignore" iterates (and stops on) the symmetric problem W_s; the result reports the true error
    loop_view = view
    if local is not None and opts.skew == "ignore" and socp.Wk is not None:
        loop_view = ContactProblem(socp.Ws, local.q, local.mu, local.cohesion, source=local.source)
    m = view.m
    r = np.zeros(3 * m) if r0 is None else np.asarray(r0, dtype=np.float64).copy()
    # the outer iterate d (3m,): d_n = s = mu ||u_t||, plus W_k r when the skew part is iterated
    d = np.zeros(3 * m) if r0 is None else outer_map(view, r, view.velocity(r), skew)
    accel = Anderson(opts.anderson_depth if opts.accel == "anderson" else 0, opts.relax)

    solvers: dict = {}  # rung -> Clarabel solver (set up once, then updated in place)
    rung = 0  # the inner tolerances are loosened by 10**rung (see _attempt); raised for good on failures
    base_tol = max(opts.tol_gap_abs, opts.tol_gap_rel, opts.tol_feas)
    max_rung = int(max(0, np.floor(np.log10(1e-8 / base_tol) + 1e-9)))
    retries: list = []

    def _attempt(rg: int, d: np.ndarray):
        """One SOCP solve at tolerances x 10**rg: (status, solution, r, u, err, err_q)."""
        sv = solvers.get(rg)
        if form == "global":
            b = socp.rhs(d[0::3])
            if sv is None:
                sv = clarabel.DefaultSolver(data["P"], data["q"], data["A"], b, socp.cones,
                                            settings(opts, deadline, 10.0 ** rg))
            else:
                sv.update(b=b)
        else:
            g = socp.linear(d)
            if sv is None:
                sv = clarabel.DefaultSolver(data["P"], g, data["A"], data["b"], socp.cones,
                                            settings(opts, deadline, 10.0 ** rg))
            else:
                sv.update(q=g)
        solvers[rg] = sv
        if deadline is not None:
            sv.set_termination_callback(lambda info, _d=deadline: time.perf_counter() > _d)
        sol = sv.solve()
        cs = str(sol.status)
        if not (np.all(np.isfinite(np.asarray(sol.x))) and np.all(np.isfinite(np.asarray(sol.z)))):
            return cs, sol, None, None, np.inf, np.inf
        rr = socp.reactions(sol)
        uu = loop_view.velocity(rr)
        e, eq = fc3d_error(loop_view, rr, uu)
        return cs, sol, rr, uu, e, eq

    hist: list = []
    outer: list = []
    best = (np.inf, None, None)
    last_progress = 0
    anderson_off = None
    relaxed: list = []
    status = "max_iter"
    stop = "max_iter outer steps"
    k = 0
    for k in range(1, max_outer + 1):
        used = rung
        cand = _attempt(used, d)
        # Clarabel did not reach the tolerances. A failure (InsufficientProgress, NumericalError, ...)
        # moves to 10x looser ones for good; "AlmostSolved" is compared, for this step only, with the
        # solve at 10x looser tolerances and the one with the smaller fc3d error is kept.
        while cand[0] not in ("Solved", "MaxTime", "CallbackTerminated") and cand[0] not in _INFEASIBLE \
                and used < max_rung:
            alt = _attempt(used + 1, d)
            retries.append({"step": k, "status": cand[0], "error": float(cand[4]), "tol_factor": 10.0 ** used,
                            "retry_status": alt[0], "retry_error": float(alt[4])})
            if cand[0] == "AlmostSolved":
                if alt[4] < cand[4]:
                    cand, used = alt, used + 1
                break
            cand, used = alt, used + 1
            rung = used
        cstat, sol, r_k, u_k, err, err_q = cand
        rec = {"step": k, "status": cstat, "iterations": int(sol.iterations), "solve_time": float(sol.solve_time),
               "tol_factor": 10.0 ** used}
        if r_k is None:
            rec["error"] = float("nan")
            outer.append(rec)
            status, stop = "failed", f"Clarabel returned non-finite values ({cstat}) at outer step {k}"
            break
        r, u = r_k, u_k
        rec["error"] = float(err)
        rec["error_q"] = float(err_q)
        if history:
            hist.append((time.perf_counter() - t0, float(err)))
        d_new = outer_map(loop_view, r, u, skew)
        ds = float(np.linalg.norm(d_new - d) / max(np.linalg.norm(d_new), EPS))
        rec["s_change"] = ds
        outer.append(rec)
        if err < opts.stall_factor * best[0]:
            last_progress = k
        if err < best[0]:
            best = (err, r.copy(), u.copy())
        if err <= tol:
            status = "converged"
            break
        if cstat in ("MaxTime", "CallbackTerminated") or (deadline is not None and time.perf_counter() > deadline):
            status, stop = "time_limit", "time limit"
            break
        if cstat in _INFEASIBLE:
            status, stop = "failed", (f"Clarabel found the SOCP of outer step {k} {cstat}: no reaction makes "
                                      "the velocities admissible (the contact problem may have no solution)")
            break
        if cstat not in _OK:
            status, stop = "stalled", f"Clarabel returned {cstat} at outer step {k}"
            break
        if not mu.any() and skew is None:
            status, stop = "stalled", "frictionless: one convex QP is the answer, its accuracy is the floor"
            break
        if ds <= opts.s_tol:
            status, stop = "stalled", (f"outer iterate stationary (change {ds:.1e} <= s_tol): the error "
                                       "is the floor of the SOCP solves (polish with 'clarabel+nsgs')")
            break
        if k - last_progress >= opts.stall_steps and accel.depth > 0 and accel.rejected > 0:
            # stalled while Anderson kept being rejected: go on with the plain fixed point
            accel.depth = 0
            last_progress = k
            anderson_off = k
        if k - last_progress >= opts.stall_steps and best[0] > STALL_FLOOR and accel.b > 0.2:
            # stalled far above the SOCP floor: the outer map is not contracting at this relaxation;
            # go on with half of it (and a fresh Anderson memory)
            accel = Anderson(accel.depth, 0.5 * accel.b)
            last_progress = k
            relaxed.append((k, accel.b))
        if k - last_progress >= opts.stall_steps:
            status, stop = "stalled", f"no error decrease by {opts.stall_factor:g} in {opts.stall_steps} outer steps"
            break
        d_next = accel.step(d, d_new)
        sn = d_next[0::3]
        if accel.last_accelerated and sn.min(initial=0.0) < -0.01 * np.abs(d_new[0::3]).max(initial=0.0):
            # the extrapolation left the domain s >= 0 by much: its secant model is wrong here
            d_next = accel.fallback(d, d_new)
        d = d_next
        d[0::3] = np.maximum(d[0::3], 0.0)  # s >= 0 keeps each SOCP bounded below
    err_best, r_best, u_best = best
    if r_best is None:
        r_best = r
        u_best = loop_view.velocity(r)
    if status == "converged":
        stop = "error <= tol"
        if loop_view is not view:
            status, stop = "stalled", ("the symmetric part W_s is solved to tol (skew='ignore'); the rest of "
                                       "the error is what W's skew part costs")
    info = {"form": form, "form_reason": reason, "outer": outer, "stop_reason": stop,
            "scale": {"alpha": socp.alpha, "beta": socp.beta,
                      **({"h": socp.h, "norm_W": socp.omega} if form == "global" else {})},
            "variables": int(socp.nv), "cones": len(socp.cones),
            "clarabel_settings": {"tol_gap_abs": opts.tol_gap_abs, "tol_gap_rel": opts.tol_gap_rel,
                                  "tol_feas": opts.tol_feas, "tol_ktratio": opts.tol_ktratio},
            "clarabel_iterations": int(sum(o["iterations"] for o in outer)),
            "clarabel_retries": retries,
            "anderson_rejected": accel.rejected, "anderson_off_at": anderson_off, "relaxed_at": relaxed,
            "asymmetry": float(getattr(view, "asymmetry", 0.0))}
    if local is not None and socp.Wk is not None:
        sym = ContactProblem(socp.Ws, local.q, local.mu, local.cohesion, source=local.source)
        e_sym, _ = fc3d_error(sym, r_best)
        u_true = local.velocity(r_best)
        S = max(np.linalg.norm(local.q), np.linalg.norm(r_best), np.linalg.norm(u_true))
        info["error_symmetric_part"] = float(e_sym)
        info["skew_residual"] = float(np.linalg.norm(socp.Wk @ r_best) / max(S, EPS))
        info["skew"] = opts.skew
    res = finish(view, r_best, tol=tol, iterations=len(outer), status=status, t0=t0, history=hist,
                 method="clarabel", info=info, u=u_best if loop_view is view else None)
    if not res.converged:
        res.message = f"{res.message} ({stop})"
    return res


solve_clarabel.accepts_global = True
solve_clarabel.options_class = Options
