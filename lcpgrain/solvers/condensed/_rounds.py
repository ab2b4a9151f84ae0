"""The condensed solve: condense, solve the condensed problem, recover, fix or release, in rounds."""
from __future__ import annotations

import math
import time

import numpy as np

from lcpgrain import _fixed
from lcpgrain.problem import ContactProblem
from lcpgrain.residual import fc3d_error, natural_map
from lcpgrain.solvers import finish, options_from
from lcpgrain.solvers.condensed._cache import CondensationCache
from lcpgrain.solvers.condensed._clusters import rigid_clusters, coarse_from_clusters, form_matches, rigid_groups
from lcpgrain.solvers.condensed._coarse import coarse_problem
from lcpgrain.solvers.condensed._factor import Factor, Fragment, Singular
from lcpgrain.solvers.condensed._fragments import dofs, gather, fragments
from lcpgrain.solvers.condensed._merge import merge_duplicates
from lcpgrain.solvers.condensed._options import BIG_COARSE, RANK_TOL, Options

__all__ = ['solve_condensed']


def _norms(problem: ContactProblem, r: np.ndarray, u: np.ndarray) -> float:
    """The normaliser of the fc3d error, max(||q||, ||r + c e_n||, ||u||)."""
    rt = r.copy()
    rt[0::3] += problem.c
    return max(_fixed.norm(problem.q), _fixed.norm(rt), _fixed.norm(u))


def _fix_fragment(problem: ContactProblem, fr: Fragment, r: np.ndarray, target: float, sweeps: int):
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
                    time_limit: float | None, history: bool, options: Options | None = None, **kw):
    """Rigid-fragment condensation, coarse solve, recovery (see the module docstring).

    Runs with BLAS on one thread (``threadpoolctl``): the condensation factors
    thousands of small dense blocks, on which a multithreaded BLAS only
    oversubscribes the cores (docs/tuning.md).

    Parameters
    ----------
    problem : ContactProblem
    tol, max_iter, r0, time_limit, history
        See :func:`lcpgrain.solve`; ``max_iter`` caps the coarse iterations summed
        over the rounds (default ``rounds * coarse_iter``).
    options : Options, optional
        The options as one object (not together with keywords).
    **kw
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

    opt = options_from(Options, "condensed", options, kw)
    with threadpool_limits(limits=1, user_api="blas"):
        return _solve_condensed(problem, tol=tol, max_iter=max_iter, r0=r0, time_limit=time_limit, history=history,
                                opt=opt)


solve_condensed.options_class = Options


def condense(problem: ContactProblem, groups, rank_tol: float = RANK_TOL,
              max_fragment: int | None = None, cache: "CondensationCache | None" = None, tol: float = 1e-8,
              clusters: bool = False):
    """(fragments, condensed (k,) bool): a :class:`Fragment` per group.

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
        WFF, WFE, E = gather(oi, ox, od, db, F, mark, nmark)
        try:
            if cache is None:
                fa, cs = Factor(WFF, rank_tol), None
            else:
                fa, cs = cache._factor(key, WFF, rank_tol, used, counts)
            direct = cache is not None and cache.refining       # S from the clusters: C is not needed
            frs.append(Fragment(F, fa, WFE, E, problem.q[dofs(F)], cs, direct=direct, WFF=WFF))
        except Singular:
            frs.append(None)
            condensed[i] = False
    if cache is not None:
        cache._end(used, counts)
    return frs, condensed


def _solve_condensed(problem: ContactProblem, *, tol: float, max_iter: int | None, r0: np.ndarray | None,
                     time_limit: float | None, history: bool, opt: Options):
    from lcpgrain.solvers import _load
    from lcpgrain.solvers.nsgs import solve_nsgs

    t0 = time.perf_counter()
    m = problem.m
    r = np.zeros(3 * m) if r0 is None else np.array(r0, dtype=np.float64).reshape(-1)
    budget = opt.rounds * opt.coarse_iter if max_iter is None else int(max_iter)
    coarse_fn = _load(opt.coarse)
    # the condensed problem's auto: NSGS gets the whole sweep budget (no early switch on
    # a predicted rate: a Newton step on a large condensed problem is costly), with
    # Anderson memory coarse_anderson; its restarts let rounding-level changes of W (the
    # cache's) pick another solution of a hyperstatic condensed problem: other reactions,
    # the same velocities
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
    body_ok = opt.body_form and form_matches(problem)
    if body_ok:
        groups = rigid_groups(problem.body_form.node, groups)
    times["build"] += time.perf_counter() - tc
    tc = time.perf_counter()
    frs, condensed = condense(problem, groups, opt.rank_tol, opt.max_fragment, opt.cache, tol, body_ok)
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
                    cl, bad = rigid_clusters(problem.body_form, frs, condensed)
                    if bad:
                        condensed[bad] = False
                        non_rigid += len(bad)
                q_rel = min(1e-8, 0.01 * tol) if opt.merge else None
                if cl is None:
                    E, coarse, internal = coarse_problem(problem, frs, condensed)
                    merge = None
                else:   # merged already, if anything merges
                    E, coarse, internal, merge = coarse_from_clusters(problem, frs, condensed, cl, q_rel)
                hit = {i for e in E[internal].tolist() for i in neighbours.get(e, []) if condensed[i]}
                if not hit:
                    break
                condensed[sorted(hit)] = False
            body_used = cl is not None
            if cl is None and q_rel is not None and coarse is not None:
                merge = merge_duplicates(coarse, q_rel)
            solved = merge.problem if merge is not None else coarse
            rebuild = False
            tol_c = None
        dE = dofs(E)
        times["build"] += time.perf_counter() - tc
        times["condense"] += time.perf_counter() - tc
        if tol_c is None:  # the coarse tolerance from the ratio of the two normalisations
            rE = r[dE] if merge is None else merge.gather(r[dE])
            uE = solved.velocity(rE) if E.size else np.zeros(0)
            tol_c = 0.7 * tol * _norms(problem, r, u) / max(_norms(solved, rE, uE), 1e-300) if E.size else tol
        tc = time.perf_counter()
        if E.size:
            fn, kw = coarse_fn, coarse_kw
            if opt.coarse == "auto" and opt.coarse_fallback_below is not None and \
                    solved.m >= opt.coarse_fallback_below:   # auto's NSGS phase alone
                fn, kw = solve_nsgs, {k: coarse_kw[k] for k in ("stall_sweeps", "predict_sweeps", "anderson")}
            elif opt.coarse == "auto":
                check = opt.coarse_fallback_check
                kw = {**coarse_kw, "fallback_check": int(check if check is not None else
                                                         (5 if solved.m >= BIG_COARSE else 50))}
            cres = fn(solved, tol=min(float(tol_c), 1.0), max_iter=int(min(opt.coarse_iter, budget - used)),
                      r0=r[dE] if merge is None else merge.gather(r[dE]), time_limit=left(), history=False, **kw)
            r[dE] = cres.r if merge is None else merge.scatter(cres.r)
            used += cres.iterations
            c_status, c_iter, c_err, c_method = cres.status, cres.iterations, cres.error, cres.method
        else:
            c_status, c_iter, c_err, c_method = "converged", 0, 0.0, None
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
                            "coarse_iterations": int(c_iter), "coarse_error": float(c_err), "coarse_method": c_method,
                            "fixed": fixed,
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
