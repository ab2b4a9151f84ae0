"""The condensation cache (lcpgrain.solvers.condensed.CondensationCache): fragment
factorisations kept between solves, reused only where W_FF allows."""
import numpy as np
import pytest

import lcpgrain
from lcpgrain import ContactProblem
from lcpgrain.dynamics.model import initial_state
from lcpgrain.dynamics.simulation import Simulation
from lcpgrain.dynamics.step import step
from lcpgrain.problem._kernels import _blocks_from_split
from lcpgrain.solvers import SolverOptionError

from _column_scene import column_model
from lcpgrain.solvers.condensed import CondensationCache, fragments

TOL = 1e-8
# the cache's tests compare reactions: they run the coarse solve's plain sweep, which
# reproduces them; with Anderson (the default) the hyperstatic column's reactions are
# not reproduced, its outcome is (test_engine_steps_with_and_without_the_cache_agree)
PLAIN = {"coarse_anderson": 0}


def _column_model(solver="condensed"):
    return column_model(solver, TOL)


@pytest.fixture(scope="module")
def column():
    model = _column_model()
    state = initial_state(model)
    for _ in range(2):
        state, rep = step(model, state, keep_problem=True, solver_options=PLAIN)
    return rep.problem


def _tangent_rotation(m, seed):
    """Q (3m, 3m) block diagonal: identity on each normal row, a random rotation of each tangent pair."""
    th = np.random.default_rng(seed).uniform(-np.pi, np.pi, m)
    Q = np.zeros((m, 3, 3))
    Q[:, 0, 0] = 1.0
    Q[:, 1, 1] = Q[:, 2, 2] = np.cos(th)
    Q[:, 1, 2] = -np.sin(th)
    Q[:, 2, 1] = np.sin(th)
    import scipy.sparse as sp
    return sp.block_diag(list(Q), format="csr")


def _agree(a, b, p):
    """Same status, and reactions within what tol allows (relative to the largest reaction)."""
    assert a.status == b.status == "converged", (a.message, b.message)
    scale = np.abs(b.r).max()
    assert np.abs(a.r - b.r).max() <= 1e-5 * scale
    assert abs(a.error - b.error) <= TOL


@pytest.mark.parametrize("coarse_anderson", [0, None])
def test_engine_steps_with_and_without_the_cache_agree(coarse_anderson):
    # the same states solved with a kept cache and without: same statuses, same outcome.
    # The plain coarse sweep (coarse_anderson=0) gives the same reactions. The column's
    # condensed problem is hyperstatic (rigid fragments on the plate): its reactions are
    # not unique, and Anderson's restarts (comparisons of residual norms) let the cache's
    # rounding-level changes of W pick another solution (25 % at a plate contact at
    # step 2), which moves the bodies the same way: the velocities after the step agree
    model = _column_model()
    state = initial_state(model)
    cache = CondensationCache()
    opts = {} if coarse_anderson is None else {"coarse_anderson": coarse_anderson}
    reused = 0
    for k in range(4):
        new_c, rc = step(model, state, solver_cache=cache, solver_options=opts)
        new_u, ru = step(model, state, solver_options=opts)
        assert rc.solver["status"] == ru.solver["status"] == "converged"
        if coarse_anderson == 0:
            assert np.abs(rc.r - ru.r).max() <= 1e-6 * np.abs(ru.r).max()
        assert np.abs(new_c.v - new_u.v).max() <= 1e-6 * np.abs(new_u.v).max()
        assert np.abs(new_c.x - new_u.x).max() <= 1e-12
        assert rc.solver["error"] <= TOL and ru.solver["error"] <= TOL
        if k:
            reused += cache.last["hits"] + cache.last["rotated"]
        state = new_c
    assert cache.stats["solves"] == 4 and cache.stats["fragments"] == 12
    assert cache.last["fragments"] == 3 and reused >= 6   # the 3 grains' bonds hold: their factors are kept
    assert len(cache) == 3


def test_a_bond_broken_in_the_engine_refactorises_that_grain_only():
    model = _column_model()
    state = initial_state(model)
    cache = CondensationCache()
    state, _ = step(model, state, solver_cache=cache, solver_options=PLAIN)
    state.bond_state.intact[:3] = False           # the 3 points of one bond face of the first grain
    new_c, rc = step(model, state, solver_cache=cache, solver_options=PLAIN)
    new_u, ru = step(model, state, solver_options=PLAIN)
    # one fragment with new contacts (a key not in the cache); the others found theirs
    assert cache.last["fragments"] == 3 and cache.last["misses"] - cache.last["changed"] == 1
    assert cache.last["hits"] + cache.last["rotated"] + cache.last["changed"] == 2 and len(cache) == 3
    assert rc.solver["status"] == ru.solver["status"] == "converged"
    assert np.abs(rc.r - ru.r).max() <= 1e-6 * np.abs(ru.r).max()


def test_simulation_keeps_a_cache_unless_told_not_to():
    sim = Simulation(_column_model(), keep_history=False)
    assert isinstance(sim.solver_cache, CondensationCache)
    sim.run(2)
    assert sim.solver_cache.stats["solves"] == 2
    off = Simulation(_column_model(), keep_history=False, condensation_cache=False)
    assert off.solver_cache is None
    off.run(2)
    assert np.allclose(off.state.x, sim.state.x, rtol=0, atol=1e-12)


def test_simulation_passes_its_solver_options_to_every_step():
    from lcpgrain.dynamics.simulation import SimulationError

    plain = Simulation(_column_model(), keep_history=False, condensation_cache=False, solver_options=PLAIN)
    default = Simulation(_column_model(), keep_history=False, condensation_cache=False)
    plain.run(2)
    default.run(2)
    new_u, ru = step(plain.model, initial_state(plain.model), solver_options=PLAIN)
    new_u, ru = step(plain.model, new_u, solver_options=PLAIN)
    assert plain.last.solver["iterations"] == ru.solver["iterations"] != default.last.solver["iterations"]
    assert np.array_equal(plain.last.r, ru.r)
    with pytest.raises(SolverOptionError, match="coarse_anderson"):
        Simulation(_column_model(), keep_history=False, solver_options={"coarse_anderson": -1}).run(1)
    with pytest.raises(SimulationError, match="solver_options"):
        Simulation(_column_model(), keep_history=False, solver_options=[("anderson", 0)])


def test_tangent_frames_turned_reuse_the_factors_and_give_the_turned_solution(column):
    p = column
    cache = CondensationCache()
    a = lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last == {"fragments": 3, "hits": 0, "rotated": 0, "misses": 3, "changed": 0}
    Q = _tangent_rotation(p.m, 1)
    pq = ContactProblem((Q.T @ p.W @ Q).tocsr(), Q.T @ p.q, p.mu, p.cohesion, ids=p.ids)
    b = lcpgrain.solve(pq, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last["rotated"] == 3 and cache.last["misses"] == 0
    fresh = lcpgrain.solve(pq, method="condensed", tol=TOL, **PLAIN)
    _agree(b, fresh, pq)
    assert a.converged
    # same problem again: plain hits, a result identical to a solve without the cache
    c = lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last["misses"] == 0
    _agree(c, lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN), p)


def test_changed_W_FF_is_factorised_again(column):
    p = column
    cache = CondensationCache()
    lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=cache)
    # W off by 1e-11 relative: above the reuse tolerance (1e-13)
    p2 = ContactProblem(p.W * (1 + 1e-11), p.q, p.mu, p.cohesion, ids=p.ids)
    res = lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last["misses"] == 3 and cache.last["changed"] == 3
    _agree(res, lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN), p2)
    # the new factors are the matrix's: the condensed problem is the one without the cache
    from lcpgrain.solvers.condensed._coarse import coarse_problem as _coarse_problem
    from lcpgrain.solvers.condensed._rounds import condense as _condense
    frs_c, on_c = _condense(p2, fragments(p2), 1e-10, None, cache)
    assert cache.last["hits"] == 3
    frs_f, on_f = _condense(p2, fragments(p2), 1e-10)
    Sc = _coarse_problem(p2, frs_c, on_c)[1]
    Sf = _coarse_problem(p2, frs_f, on_f)[1]
    assert np.abs((Sc.W - Sf.W).toarray()).max() <= 1e-12 * np.abs(Sf.W).max()
    # a looser reuse tolerance takes a 1e-11 change as it is (None: min(1e-8, 1e-4 tol) = 1e-12 here: not)
    for rtol, hits in ((1e-9, 3), (None, 0)):
        c = CondensationCache(rtol=rtol)
        lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=c)
        lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN, cache=c)
        assert c.last["hits"] == hits
    loose = CondensationCache(rtol=1e-9)
    lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=loose)
    lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN, cache=loose)
    assert loose.last["hits"] == 3


def test_a_changed_bond_set_or_missing_ids_are_not_reused(column):
    p = column
    cache = CondensationCache()
    lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=cache)
    # one bond of the first grain lost (its cohesion 0): that fragment has new contacts, a new key
    first = fragments(p)[0]
    c = p.c.copy()
    c[first[0]] = 0.0
    p2 = ContactProblem(p.W, p.q, p.mu, c, ids=p.ids)
    res = lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last["misses"] == 1 and cache.last["hits"] == 2 and cache.last["changed"] == 0
    _agree(res, lcpgrain.solve(p2, method="condensed", tol=TOL, **PLAIN), p2)
    assert len(cache) == 3    # the old entry of that grain was dropped
    # contacts reordered: keys are ids, the factors still serve
    perm = np.random.default_rng(2).permutation(p.m)
    d = (3 * perm[:, None] + np.arange(3)).ravel()
    pp = ContactProblem(p.W[d][:, d], p.q[d], p.mu[perm], p.cohesion[perm], ids=p.ids[perm])
    lcpgrain.solve(p, method="condensed", tol=TOL, **PLAIN, cache=cache)
    res = lcpgrain.solve(pp, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert cache.last["misses"] == 0
    _agree(res, lcpgrain.solve(pp, method="condensed", tol=TOL, **PLAIN), pp)
    # no ids, or repeated ids: the cache is not used
    for ids in (None, np.zeros(p.m, dtype=np.int64)):
        q = ContactProblem(p.W, p.q, p.mu, p.cohesion, ids=ids)
        res = lcpgrain.solve(q, method="condensed", tol=TOL, **PLAIN, cache=cache)
        assert cache.last is None and "cache" not in res.info and res.converged


def test_auto_passes_the_cache_and_bad_caches_raise(column):
    cache = CondensationCache()
    lcpgrain.solve(column, method="auto", tol=TOL, bonded="condensed", cache=cache)
    assert cache.stats["solves"] == 1
    with pytest.raises(SolverOptionError):
        lcpgrain.solve(column, method="condensed", tol=TOL, **PLAIN, cache={})
    with pytest.raises(SolverOptionError):
        CondensationCache(rtol=1e-3)


def test_block_view_from_the_split_view_is_the_bsr_conversion(column):
    p = column
    assert "split_blocks" in p.__dict__
    B = p.blocks
    fresh = ContactProblem(p.W, p.q, p.mu, p.cohesion).blocks
    for k in ("indptr", "indices", "data", "diag"):
        assert np.array_equal(getattr(B, k), getattr(fresh, k))
    # a missing diagonal block goes back nowhere
    oi, ox, od, db, has = p.split_blocks
    has = has.copy()
    has[5] = False
    indptr, indices, data, diag = _blocks_from_split(oi, ox, od, db, has)
    assert diag[5] == -1 and indices.size == B.indices.size - 1 and (diag[has] >= 0).all()


def test_auto_reuse_tolerance_is_loose_only_where_S_comes_from_the_clusters(column):
    # the engine's problems carry W's factors: S is the clusters' and does not depend on the
    # fragments' factors, so "auto" takes None's min(1e-8, 1e-4 tol); without them, 1e-13
    assert column.body_form is not None
    assert CondensationCache().rtol == 1e-13
    cache = CondensationCache(rtol="auto")
    res = lcpgrain.solve(column, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert res.info["body_form"] and cache._rtol == min(1e-8, 1e-4 * TOL)
    bare = ContactProblem(column.W, column.q, column.mu, column.cohesion, ids=column.ids)
    res = lcpgrain.solve(bare, method="condensed", tol=TOL, **PLAIN, cache=cache)
    assert not res.info["body_form"] and cache._rtol == 1e-13
    with pytest.raises(SolverOptionError, match="'auto', 'refine', None or a float"):
        CondensationCache(rtol="loose")


def _fragment_system(column, seed=0):
    """(F, WFF, WFE, E, qF, rE) of the column's first fragment, with q_F in the range of W_FF."""
    from lcpgrain.solvers.condensed._fragments import dofs, gather
    p = column
    F = fragments(p)[0]
    oi, ox, od, db = p.split_blocks[:4]
    mark = np.full(p.m, -1, dtype=np.int64)
    WFF, WFE, E = gather(oi, ox, od, db, F, mark, np.full(p.m, -1, dtype=np.int64))
    rng = np.random.default_rng(seed)
    rE = rng.normal(size=WFE.shape[1])
    return F, WFF, WFE, E, p.q[dofs(F)], rE


def test_refined_solves_with_another_factor_are_those_of_a_fresh_one(column):
    from lcpgrain.solvers.condensed._factor import Factor, Fragment
    F, W0, WFE0, E, _, rE = _fragment_system(column)
    n = W0.shape[0]
    rng = np.random.default_rng(1)
    # the fragment's contacts slightly moved, H_F -> H_F T^T: W_FF and W_FE change together
    # (a congruence of relative size 1e-8: W_FF's range turns), as from one step to the next
    T = np.eye(n) + 1e-8 * rng.normal(size=(n, n)) / np.sqrt(n)
    W1 = T @ W0 @ T.T
    W1 = 0.5 * (W1 + W1.T)
    WFE = T @ WFE0
    qF = -WFE @ rE - W1 @ rng.normal(size=n)          # u_F = 0 has a solution
    old, fresh = Factor(W0, 1e-10), Factor(W1, 1e-10)
    own = Fragment(F, fresh, WFE, E, qF)               # C and g formed, the fragment's own factor
    stale = Fragment(F, old, WFE, E, qF)
    refined = Fragment(F, old, WFE, E, qF, direct=True, WFF=W1)
    assert refined.C is None and refined.steps > 0 and Fragment(F, fresh, WFE, E, qF, direct=True).steps == 0

    def u(r):
        return np.abs(W1 @ r + WFE @ rE + qF).max()
    r_own, r_stale, r_ref = own.recover(rE), stale.recover(rE), refined.recover(rE)
    scale = np.abs(W1).max() * np.abs(r_own).max()
    assert u(r_own) <= 1e-13 * scale
    assert u(r_stale) > 1e-10 * scale                  # the stale factor leaves F moving
    assert u(r_ref) <= 1e-13 * scale                   # refined: rigid as with its own factor
    # the reactions: the fresh minimum-norm ones but for a null-space part of the order of the turn (1e-8)
    d_ref = np.abs(r_ref - r_own).max() / np.abs(r_own).max()
    d_stale = np.abs(r_stale - r_own).max() / np.abs(r_own).max()
    assert d_ref <= 1e-6 and d_ref < d_stale
    # E's part of the condensed free velocity does not see the null space: that of the own factor
    cq = own.coupled_q()
    assert np.abs(refined.coupled_q() - cq).max() <= 1e-12 * np.abs(cq).max()
    assert np.abs(stale.coupled_q() - cq).max() > 1e-10 * np.abs(cq).max()
    assert refined.range_defect <= 1e-13 * np.abs(qF).max()


def test_refine_mode_reuses_within_its_tolerance_and_keeps_the_step_of_a_fresh_factor():
    # engine steps of the column (S from the rigid clusters): with rtol="refine" the factors
    # are reused and the steps are those without the cache to far below the tolerance
    model = _column_model()
    state = initial_state(model)
    cache = CondensationCache(rtol="refine")
    reused = 0
    for k in range(4):
        new_c, rc = step(model, state, solver_cache=cache, solver_options=PLAIN)
        new_u, ru = step(model, state, solver_options=PLAIN)
        assert cache.refining and cache._rtol == 1e-7
        assert rc.solver["status"] == ru.solver["status"] == "converged"
        assert np.abs(rc.r - ru.r).max() <= 1e-6 * np.abs(ru.r).max()
        assert np.abs(new_c.v - new_u.v).max() <= 1e-9 * np.abs(new_u.v).max()
        if k:
            reused += cache.last["hits"] + cache.last["rotated"]
        state = new_c
    assert reused == 9                                 # every grain's factor after the first step
    with pytest.raises(SolverOptionError, match="'auto', 'refine', None or a float"):
        CondensationCache(rtol="loose")
