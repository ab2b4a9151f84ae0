"""``method="auto"``: NSGS first, a global method when NSGS stalls.

NSGS (:mod:`lcpgrain.solvers.nsgs`) is the fastest method on most NSCD steps but can
stall on rank-deficient or badly coupled problems. ``auto`` runs NSGS, with Anderson
acceleration, under a stagnation window (and optionally a sweep prediction from its
observed convergence rate, off by default); when NSGS does not converge, the robust
method (``fallback``: "newton", else "prox" when Newton's module is absent) takes over.
The history is one curve on one clock. NSGS's own stall remedy (relaxed, alternating
sweeps from its best iterate, :class:`lcpgrain.solvers.nsgs.Options`) is tried before
it gives up.

Bonded problems (cohesion c_a > 0) with at least ``condense_above`` contacts go to the
rigid-fragment condensation (:mod:`lcpgrain.solvers.condensed`; option ``bonded``): the
sticking bonds of every intact fragment are eliminated exactly, the problem of the
rigid fragments is solved by this same strategy, and the bond reactions are recovered.
The choice depends only on the problem (its size and cohesion), never on the clock.

With a budget (``time_limit`` or ``max_iter`` given, ``spend_budget`` on, and the problem
not condensed), ``auto`` does not stop when NSGS and one fallback run have failed: it keeps going, in
rounds of restarts (:func:`_spend`), until the tolerance is met or the budget is spent,
and returns the best iterate of all phases; ``info["final_method"]`` names the method
that produced it. ``max_iter`` is then the total of the phases' iterations (NSGS sweeps,
Newton steps, PROX outer steps, each counting one), and ``fallback_check`` does not
apply. Without a budget, NSGS and one fallback run, and ``max_iter`` caps NSGS's sweeps
only; ``spend_budget=False`` keeps that path when ``time_limit`` or ``max_iter`` is given
(then only a cap: an engine's per-step safeguard that must not cost its whole time on
steps no restart improves).

The measurements behind the defaults (window, Anderson memory, fallback start and
check, condensation threshold) are in docs/tuning.md, "auto".
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lcpgrain.solvers import SolverOptionError, check_option_types, finish, options_from, registered

__all__ = ["Options", "solve_auto"]


@dataclass(frozen=True)
class Options:
    """Options of ``auto`` (frozen; checked on construction, :class:`lcpgrain.solvers.SolverOptionError`).

    Attributes
    ----------
    nsgs_sweeps : int
        Sweep budget of the first NSGS phase (default 20000).
    stall_sweeps : int
        NSGS stagnation window (sweeps without halving the error) before switching (default 5000).
    predict_sweeps : int
        Switch as soon as NSGS's observed rate predicts more sweeps than this to reach
        tol (0, the default: never).
    fallback : str
        Method used after NSGS: a registered method other than "auto"; "newton" (default)
        or "prox". A method whose back end is not installed is replaced by "prox".
    fallback_iter : int or None
        Iteration cap of the fallback method (None: the method's own, 200 Newton
        steps, 500 PROX steps).
    fallback_check : int
        A Newton fallback whose best error is not below NSGS's after this many steps
        is stopped there (Newton's ``check_at`` / ``check_above``) and NSGS's iterate is
        returned; 0: never; a value at or above the fallback's cap never acts (default 50).
    fallback_start : str
        Start of the fallback method: "zero" (r = 0, default), "r0" (the caller's r0,
        zero if none) or "nsgs" (NSGS's best iterate).
    bonded : str
        What a problem with cohesion gets: "size" (default: the rigid-fragment
        condensation, :mod:`lcpgrain.solvers.condensed`, from ``condense_above``
        contacts on, NSGS then the fallback below), "condensed" (always) or
        "nsgs" (never).
    condense_above : int
        Contacts from which "size" condenses (default 1000).
    cache : lcpgrain.solvers.condensed.CondensationCache or None
        Passed to the condensation (its fragment factorisations kept between calls);
        unused when the problem is not condensed.
    anderson, anderson_every : int
        NSGS's Anderson acceleration (:class:`lcpgrain.solvers.nsgs.Options`; 0: off;
        defaults 5 and 1) in the first phase, and ``anderson`` also in the condensed
        problem's NSGS (``coarse_anderson`` of :class:`lcpgrain.solvers.condensed.Options`).
    body_form : bool
        NSGS sweeps in the body form when the problem carries W's factors
        (``body_form`` of :class:`lcpgrain.solvers.nsgs.Options`), and the condensation
        gives its condensed problem one. False: W's explicit rows.
    restart_steps : int
        With a budget: the fallback steps of the first round of restarts, doubled every
        round (default 1000). Unused without a budget.
    restart_rho : float
        With a budget: ``rho_scale`` of the Newton restarted from the best iterate
        (:class:`lcpgrain.solvers.newton.Options`; default 10). Unused without a budget.
    spend_budget : bool
        True (default): a ``time_limit`` or ``max_iter`` is a budget spent on restarts
        (:func:`_spend`); False: only a cap on NSGS and the one fallback.
    """

    nsgs_sweeps: int = 20000
    stall_sweeps: int = 5000
    predict_sweeps: int = 0
    fallback: str = "newton"
    fallback_iter: int | None = None
    fallback_check: int = 50
    fallback_start: str = "zero"
    bonded: str = "size"
    condense_above: int = 1000
    cache: "object | None" = None
    anderson: int = 5
    anderson_every: int = 1
    body_form: bool = True
    restart_steps: int = 1000
    restart_rho: float = 10.0
    spend_budget: bool = True

    def __post_init__(self):
        check_option_types(self, "auto")
        if self.fallback == "auto" or self.fallback not in registered():
            raise SolverOptionError(f"option fallback must be a method other than 'auto' "
                                    f"({', '.join(n for n in registered() if n != 'auto')}), got {self.fallback!r}")
        if self.fallback_start not in ("zero", "r0", "nsgs"):
            raise SolverOptionError(f"option fallback_start must be 'zero', 'r0' or 'nsgs', "
                                    f"got {self.fallback_start!r}")
        for name, low in (("fallback_iter", 1), ("fallback_check", 0), ("restart_steps", 1)):
            v = getattr(self, name)
            if v is None and name == "fallback_iter":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise SolverOptionError(f"option {name} must be an integer >= {low}, got {v!r}")
        if not (np.isfinite(self.restart_rho) and self.restart_rho > 0):
            raise SolverOptionError(f"option restart_rho must be a positive finite number, got {self.restart_rho!r}")
        if self.bonded not in ("size", "condensed", "nsgs"):
            raise SolverOptionError(f"option bonded must be 'size', 'condensed' or 'nsgs', got {self.bonded!r}")
        for name, low, high in (("nsgs_sweeps", 1, None), ("stall_sweeps", 1, None), ("predict_sweeps", 0, None),
                                ("condense_above", 0, None), ("anderson", 0, 100), ("anderson_every", 1, None)):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low
                    or (high is not None and v > high)):
                span = f"in [{low}, {high}]" if high is not None else f">= {low}"
                raise SolverOptionError(f"option {name} must be an integer {span}, got {v!r}")
        if self.cache is not None:
            from lcpgrain.solvers.condensed import CondensationCache

            if not isinstance(self.cache, CondensationCache):
                raise SolverOptionError(f"option cache must be a CondensationCache or None, "
                                        f"got {type(self.cache).__name__}")


_DEFAULTS = Options()


def _nsgs_options(opts: Options) -> dict:
    """The options of the first NSGS phase."""
    return {"stall_sweeps": opts.stall_sweeps, "predict_sweeps": opts.predict_sweeps, "anderson": opts.anderson,
            "anderson_every": opts.anderson_every, "body_form": opts.body_form}


_DEFAULT_NSGS = _nsgs_options(_DEFAULTS)
_NSGS: list = [None]   # lcpgrain.solvers.nsgs.solve_nsgs once imported


def solve_auto(problem, *, tol, max_iter, r0, time_limit, history, options=None, **kw):
    """NSGS, then the fallback method (see the module docstring).

    Parameters
    ----------
    problem : ContactProblem
    tol, max_iter, r0, time_limit, history
        See :func:`lcpgrain.solve` (``max_iter`` and ``time_limit`` make a budget).
    options : Options, optional
        The options as one object (not together with keywords).
    **kw
        See :class:`Options`.

    Returns
    -------
    SolveResult
        ``info["phases"]``: (method, status, iterations, error) per phase;
        ``info["final_method"]``: the method of the phase that produced r.
    """
    solve_nsgs = _NSGS[0]
    if solve_nsgs is None:   # imported on first use (the registry imports methods lazily)
        from lcpgrain.solvers.nsgs import solve_nsgs
        _NSGS[0] = solve_nsgs
    if options is not None or kw:
        opts = options_from(Options, "auto", options, kw)
        nsgs_kw = _nsgs_options(opts)
    else:
        opts, nsgs_kw = _DEFAULTS, _DEFAULT_NSGS
    # "size" leaves elastic bonds (W + eps on the bond rows, marked by the engine) to NSGS:
    # the condensation eliminates fragments as rigid bodies
    condense = opts.bonded == "condensed" or (opts.bonded == "size" and problem.m >= opts.condense_above
                                              and not problem.elastic_bonds)
    if condense and problem.cohesion is not None:
        from lcpgrain.solvers.condensed import solve_condensed

        res = solve_condensed(problem, tol=tol, max_iter=max_iter, r0=r0, time_limit=time_limit, history=history,
                              coarse="auto", coarse_anderson=opts.anderson, body_form=opts.body_form,
                              **({} if opts.cache is None else {"cache": opts.cache}))
        res.info["phases"] = [("condensed", res.status, res.iterations, res.error)]
        res.info["final_method"] = "condensed"
        res.method = "auto"
        return res
    t0 = time.perf_counter()
    first = solve_nsgs(problem, tol=tol, max_iter=min(opts.nsgs_sweeps, max_iter or opts.nsgs_sweeps), r0=r0,
                       time_limit=time_limit, history=history, **nsgs_kw)
    if opts.spend_budget and (time_limit is not None or max_iter is not None):
        return _spend(problem, first, tol=tol, max_iter=max_iter, time_limit=time_limit, history=history,
                      opts=opts, r0=r0, t0=t0)
    if first.converged or first.status == "time_limit":
        first.method = "auto"
        first.info["phases"] = [("nsgs", first.status, first.iterations, first.error)]
        first.info["final_method"] = "nsgs"
        return first
    from lcpgrain.solvers import _load, methods
    fallback = opts.fallback if opts.fallback in methods() else "prox"
    left = None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-3)
    fn = _load(fallback)
    start = {"zero": None, "r0": r0, "nsgs": first.r}[opts.fallback_start]
    check = ({"check_at": int(opts.fallback_check), "check_above": float(first.error)}
             if fallback == "newton" and opts.fallback_check > 0 and np.isfinite(first.error) else {})
    second = fn(problem, tol=tol, max_iter=opts.fallback_iter, r0=start, time_limit=left, history=history, **check)
    offset = first.wall_s
    hist = list(first.history) + [(t + offset, e) for t, e in second.history] if history else []
    best = second if not np.isfinite(first.error) or second.error <= first.error else first
    return finish(problem, best.r, tol=tol, iterations=first.iterations + second.iterations, status=best.status,
                  t0=t0, history=hist, method="auto",
                  info={"phases": [("nsgs", first.status, first.iterations, first.error),
                                   (fallback, second.status, second.iterations, second.error)],
                        "fallback_start": opts.fallback_start,
                        "nsgs": first.info, fallback: second.info,
                        "final_method": "nsgs" if best is first else fallback},
                  u=best.u, errors=(best.error, best.error_q))


solve_auto.options_class = Options

#: PROX's outer steps in a restart from the best iterate (see :func:`_spend`).
PROX_STEPS = 50


def _spend(problem, first, *, tol, max_iter, time_limit, history, opts, r0, t0):
    """``auto`` with a budget: phases until tol is met or the budget is spent.

    The budget is ``time_limit`` (s, from ``t0``) and/or ``max_iter`` (the total of the
    phases' iterations: NSGS sweeps, Newton steps, PROX outer steps). Each phase is
    given what is left of both. After ``first`` (the NSGS phase) come rounds
    k = 0, 1, ..., each of up to four phases, with the cap n_k = ``restart_steps`` 2^k:

    1. the fallback method from ``fallback_start``, n_k steps (``fallback_iter``
       steps if set), without the fallback check;
    2. NSGS (the first phase's options, ``nsgs_sweeps``) from the best iterate so far;
    3. PROX (``PROX_STEPS`` outer steps) from the best iterate;
    4. Newton with ``rho_scale`` = ``restart_rho`` from the best iterate, n_k steps
       (when the fallback is Newton).

    Newton's path to a solution on jammed packings is long and not monotone, so it is
    never cut into pieces: a later round runs it again, longer. A phase is skipped when
    its last run had the same start and ended below its cap, or had the same start
    and at least the same cap (the methods are deterministic: the same result); a
    round where every phase is skipped ends the schedule, status "stalled". Every
    choice depends on errors and iteration counts, and on the clock only through
    ``time_limit``.

    The result is the best iterate over all phases, by the error of r measured afresh
    (:func:`lcpgrain.residual.fc3d_error` of W r + q). ``info["final_method"]`` is
    the method of the phase that produced it, ``info["final_phase"]`` that phase's
    index in ``info["phases"]`` ((method, status, iterations, error) per phase) and
    in ``info["schedule"]`` (one dict per phase: method, start, options, cap, status,
    iterations, error, wall_s, and the method's own info); ``info["nsgs"]`` is the
    first phase's info, as without a budget.
    """
    from lcpgrain.residual import fc3d_error
    from lcpgrain.solvers import _load, methods
    from lcpgrain.solvers.nsgs import solve_nsgs

    deadline = None if time_limit is None else t0 + time_limit
    fallback = opts.fallback if opts.fallback in methods() else "prox"
    nsgs_kw = {"stall_sweeps": opts.stall_sweeps, "predict_sweeps": opts.predict_sweeps, "anderson": opts.anderson,
               "anderson_every": opts.anderson_every, "body_form": opts.body_form}
    phases: list = []
    schedule: list = []
    hist: list = []
    spent = 0
    best = None     # [error, error_q, r, method, phase index]
    stop = None

    def record(name, start, kw, cap, res, started):
        nonlocal spent, best
        spent += res.iterations
        err, err_q = fc3d_error(problem, res.r)
        phases.append((name, res.status, res.iterations, float(err)))
        schedule.append({"method": name, "start": start, "options": dict(kw), "cap": cap, "status": res.status,
                         "iterations": res.iterations, "error": float(err), "wall_s": res.wall_s,
                         "info": res.info})
        if history:
            hist.extend((t + started - t0, e) for t, e in res.history)
        if np.isfinite(err) and (best is None or err < best[0]):
            best = [float(err), float(err_q), res.r, name, len(phases) - 1]

    def run(name, start, r_start, cap, kw):
        """One phase within what is left of the budget; False: nothing left (not run)."""
        nonlocal stop
        started = time.perf_counter()
        left = None
        if deadline is not None:
            left = deadline - started
            if left <= 0.0:
                stop = "time_limit"
                return False
        it = cap
        if max_iter is not None:
            if max_iter - spent < 1:
                stop = "max_iter"
                return False
            it = min(it, max_iter - spent)
        fn = solve_nsgs if name == "nsgs" else _load(name)
        res = fn(problem, tol=tol, max_iter=it, r0=r_start, time_limit=left, history=history, **kw)
        record(name, start, kw, cap, res, started)
        return True

    record("nsgs", "zero" if r0 is None else "r0", {}, None, first, t0)
    fb_start = {"zero": None, "r0": r0, "nsgs": first.r}[opts.fallback_start]
    last: dict = {}     # phase -> (start, cap, status) of its last run
    k = 0
    while stop is None and not (best is not None and best[0] <= tol):
        n_k = opts.restart_steps << min(k, 60)    # restart_steps 2^k
        rnd = [(fallback, opts.fallback_start, {}, n_k if opts.fallback_iter is None else opts.fallback_iter),
               ("nsgs", "best", nsgs_kw, opts.nsgs_sweeps), ("prox", "best", {}, PROX_STEPS)]
        if fallback == "newton":
            rnd.append(("newton", "best", {"rho_scale": opts.restart_rho}, n_k))
        ran = False
        for j, (name, start, kw, cap) in enumerate(rnd):
            if start == "best":
                at, r_start = (None, None) if best is None else (best[4], best[2])
            else:
                at, r_start = start, fb_start
            prev = last.get(j)
            if prev is not None and prev[0] == at and (prev[2] != "max_iter" or prev[1] >= cap):
                continue
            if not run(name, start, r_start, cap, kw):
                break
            ran = True
            last[j] = (at, cap, phases[-1][1])
            if best is not None and best[0] <= tol:
                break
        if stop is None and not ran:
            stop = "stalled"
        k += 1
    if best is None:    # no finite iterate in any phase
        r, method, idx = first.r, "nsgs", 0
    else:
        r, method, idx = best[2], best[3], best[4]
    status = "converged" if best is not None and best[0] <= tol else stop
    return finish(problem, r, tol=tol, iterations=spent, status=status, t0=t0, history=hist, method="auto",
                  info={"phases": phases, "schedule": schedule, "final_method": method, "final_phase": idx,
                        "fallback_start": opts.fallback_start, "nsgs": first.info,
                        "budget": {"time_limit": time_limit, "max_iter": max_iter}})
