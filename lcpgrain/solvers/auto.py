"""``method="auto"``: NSGS first, a global method when NSGS stalls.

NSGS (:mod:`lcpgrain.solvers.nsgs`) is the fastest method on most NSCD steps but
can stall on rank-deficient or badly coupled problems (NOTES.md: spheres in a
box, Capsules). ``auto`` runs NSGS with a short stagnation window; when it does
not converge, it continues from NSGS's best iterate with the robust method
("newton" when available, else "prox"). The history is one curve on one clock.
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
    """

    nsgs_sweeps: int = 2000
    stall_sweeps: int = 300
    predict_sweeps: int = 1000
    fallback: str = "newton"


def solve_auto(problem, *, tol, max_iter, r0, time_limit, history, **options):
    """NSGS, then the fallback method from NSGS's best iterate (see module docstring)."""
    from lcpgrain.solvers import _load, methods
    from lcpgrain.solvers.nsgs import solve_nsgs

    opts = make_options(Options, "auto", options)
    t0 = time.perf_counter()
    first = solve_nsgs(problem, tol=tol, max_iter=min(opts.nsgs_sweeps, max_iter or opts.nsgs_sweeps), r0=r0,
                       time_limit=time_limit, history=True, stall_sweeps=opts.stall_sweeps,
                       predict_sweeps=opts.predict_sweeps)
    if first.converged or first.status == "time_limit":
        first.method = "auto"
        first.info["phases"] = [("nsgs", first.status, first.iterations, first.error)]
        if not history:
            first.history = []
        return first
    fallback = opts.fallback if opts.fallback in methods() else "prox"
    left = None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-3)
    fn = _load(fallback)
    second = fn(problem, tol=tol, max_iter=None, r0=first.r, time_limit=left, history=True)
    offset = first.wall_s
    hist = list(first.history) + [(t + offset, e) for t, e in second.history]
    best = second if second.error <= first.error else first
    return finish(problem, best.r, tol=tol, iterations=first.iterations + second.iterations, status=best.status,
                  t0=t0, history=hist if history else [], method="auto",
                  info={"phases": [("nsgs", first.status, first.iterations, first.error),
                                   (fallback, second.status, second.iterations, second.error)],
                        "nsgs": first.info, fallback: second.info})
