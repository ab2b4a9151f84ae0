"""``method="auto"``: NSGS first, a global method when NSGS is predicted too slow.

NSGS (:mod:`lcpgrain.solvers.nsgs`) is the fastest method on most NSCD steps but
can stall on rank-deficient or badly coupled problems (NOTES.md: spheres in a
box, Capsules). ``auto`` runs NSGS with a short stagnation window and a sweep
prediction (its observed convergence rate); when NSGS does not converge, the
robust method ("newton" when available, else "prox") takes over. The history is
one curve on one clock.

Where the fallback starts: from NSGS's best iterate when that one is already
within ``warm_factor`` times tol (a few Newton steps finish it), else from the
caller's start (``r0``, zeros by default). Measured on the shared FCLIB problems
at tol 1e-8: Newton from an NSGS plateau iterate took 2.5-20x more steps than
from r = 0 (Capsules-i125: 54-200 steps against 10; spheres-in-a-box: 23-44
against 17), while at tol 1e-4 on spheres-in-a-box, from the plateau at 1.6e-4,
it needed 2-3 steps against 7.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from lcpgrain.solvers import finish, make_options

__all__ = ["Options", "solve_auto"]


@dataclass
class Options:
    """Options of ``auto``.

    Attributes
    ----------
    nsgs_sweeps : int
        Sweep budget of the first NSGS phase.
    stall_sweeps : int
        NSGS stagnation window (sweeps without halving the error) before switching.
    predict_sweeps : int
        Switch as soon as NSGS's observed rate predicts more sweeps than this to reach tol.
    fallback : str
        Method used after NSGS: "newton" or "prox" ("newton" falls back to "prox"
        when its module is absent).
    warm_factor : float
        The fallback starts from NSGS's best iterate if its error is <= warm_factor * tol,
        else from the caller's r0 (see the module docstring).
    """

    nsgs_sweeps: int = 2000
    stall_sweeps: int = 300
    predict_sweeps: int = 1000
    fallback: str = "newton"
    warm_factor: float = 10.0


_DEFAULTS = Options()


def solve_auto(problem, *, tol, max_iter, r0, time_limit, history, **options):
    """NSGS, then the fallback method (see the module docstring)."""
    from lcpgrain.solvers.nsgs import solve_nsgs

    opts = make_options(Options, "auto", options) if options else _DEFAULTS
    t0 = time.perf_counter()
    first = solve_nsgs(problem, tol=tol, max_iter=min(opts.nsgs_sweeps, max_iter or opts.nsgs_sweeps), r0=r0,
                       time_limit=time_limit, history=history, stall_sweeps=opts.stall_sweeps,
                       predict_sweeps=opts.predict_sweeps)
    if first.converged or first.status == "time_limit":
        first.method = "auto"
        first.info["phases"] = [("nsgs", first.status, first.iterations, first.error)]
        return first
    from lcpgrain.solvers import _load, methods
    fallback = opts.fallback if opts.fallback in methods() else "prox"
    left = None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-3)
    fn = _load(fallback)
    warm = first.error <= opts.warm_factor * tol
    second = fn(problem, tol=tol, max_iter=None, r0=first.r if warm else r0, time_limit=left, history=history)
    offset = first.wall_s
    hist = list(first.history) + [(t + offset, e) for t, e in second.history] if history else []
    best = second if second.error <= first.error else first
    return finish(problem, best.r, tol=tol, iterations=first.iterations + second.iterations, status=best.status,
                  t0=t0, history=hist, method="auto",
                  info={"phases": [("nsgs", first.status, first.iterations, first.error),
                                   (fallback, second.status, second.iterations, second.error)],
                        "fallback_start": "nsgs" if warm else "r0",
                        "nsgs": first.info, fallback: second.info}, u=best.u, errors=(best.error, best.error_q))
