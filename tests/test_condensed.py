"""Bonded problems: the rigid-fragment condensation (lcpgrain.solvers.condensed) and auto's choice."""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st

import lcpgrain
from lcpgrain import ContactProblem
from lcpgrain.dynamics.model import initial_state
from lcpgrain.dynamics.step import step
from lcpgrain.generate import granular_problem, random_local_problem
from lcpgrain.solvers import SolverOptionError

from _column_scene import column_model
from lcpgrain.solvers.condensed import fragments
from lcpgrain.solvers.condensed._coarse import coarse_problem as _coarse_problem
from lcpgrain.solvers.condensed._fragments import dofs as _dofs
from lcpgrain.solvers.condensed._merge import merge_duplicates as _merge_duplicates
from lcpgrain.solvers.condensed._rounds import condense as _condense
from lcpgrain.verify import certificates


@pytest.fixture(scope="module")
def column():
    """Step 2 of a column of 3 breakable grains (12 tetrahedra, 54 bond points each) on a
    floor under a plate pressed by 200 N: 186 contacts, 162 of them bond points."""
    model = column_model("newton", 1e-10)
    state = initial_state(model)
    for _ in range(2):
        state, rep = step(model, state, keep_problem=True)
    return rep.problem


def _condensation(p):
    groups = fragments(p)
    frs, condensed = _condense(p, groups, 1e-10)
    assert condensed.all()
    return groups, frs


def test_fragments_are_the_grains(column):
    p = column
    groups = fragments(p)
    assert p.m == 186 and [len(g) for g in groups] == [54, 54, 54]
    assert np.array_equal(np.sort(np.concatenate(groups)), np.flatnonzero(p.c > 0))
    # a rigid cluster of 12 tetrahedra: rank 6 x 12 - 6 of its 162 bond rows
    _, frs = _condensation(p)
    assert [fr.rank for fr in frs] == [66, 66, 66]


def test_condensed_problem_is_the_schur_complement_and_recovery_keeps_fragments_rigid(column):
    W = column.W.toarray()
    b = _dofs(np.flatnonzero(column.c > 0))
    # q_F has a part outside range(W_FF) of 1e-10 relative (the bonds' drift correction
    # is consistent to first order only); on that part generalised inverses differ, so
    # compare on a q whose bond part lies in the range
    w, V = np.linalg.eigh(W[np.ix_(b, b)])
    Vr = V[:, w > 1e-10 * w.max()]
    q = column.q.copy()
    q[b] = Vr @ (Vr.T @ q[b])
    p = ContactProblem(column.W, q, column.mu, column.cohesion)
    groups, frs = _condensation(p)
    assert max(fr.range_defect for fr in frs) <= 1e-15 * np.abs(q).max()
    assert max(fr.range_defect for fr in _condensation(column)[1]) > 0.0
    E, coarse, internal = _coarse_problem(p, frs, np.ones(len(frs), dtype=bool))
    assert not internal.any()
    e = _dofs(E)
    # independent: dense pseudo-inverse of the bond block
    Zp = np.linalg.pinv(W[np.ix_(b, b)], rcond=1e-10, hermitian=True)
    S = W[np.ix_(e, e)] - W[np.ix_(e, b)] @ Zp @ W[np.ix_(b, e)]
    qc = p.q[e] - W[np.ix_(e, b)] @ Zp @ p.q[b]
    assert np.abs(coarse.W.toarray() - S).max() <= 1e-10 * np.abs(S).max()
    assert np.abs(coarse.q - qc).max() <= 1e-10 * np.abs(qc).max()
    # the recovered bond reactions keep u_F = 0, and u_E is the condensed problem's
    rE = np.random.default_rng(0).uniform(0.0, 1e-3, size=e.size)
    r = np.zeros(3 * p.m)
    r[e] = rE
    for fr in frs:
        r[fr.dofs] = fr.recover(r[fr.dofs_E])
    u = p.velocity(r)
    assert np.abs(u[b]).max() <= 1e-9 * np.abs(u).max()
    assert np.allclose(u[e], coarse.velocity(rE), rtol=0, atol=1e-10 * np.abs(u).max())
    # the minimum-norm choice: orthogonal (in D-scaled variables) to the null space of W_FF,
    # D = sqrt(W_nn) on normal rows, sqrt((W_t1t1 + W_t2t2) / 2) on both tangent rows
    fr = frs[0]
    WFF = W[np.ix_(fr.dofs, fr.dofs)]
    dd = np.diag(WFF).reshape(-1, 3)
    d = np.sqrt(np.column_stack([dd[:, 0], (dd[:, 1] + dd[:, 2]) / 2, (dd[:, 1] + dd[:, 2]) / 2]).ravel())
    w, V = np.linalg.eigh(WFF / np.outer(d, d))
    null = V[:, w < 1e-10 * w.max()]
    assert np.abs(null.T @ (d * r[fr.dofs])).max() <= 1e-9 * np.abs(d * r[fr.dofs]).max()


def test_condensed_converges_where_nsgs_stalls(column):
    p = column
    res = lcpgrain.solve(p, method="condensed", tol=1e-8)
    assert res.converged and res.error <= 1e-8, res.message
    assert res.info["fragments"] == 3 and res.info["released"] == 0
    cert = certificates(p, res.r, res.u, tol=1e-6)
    assert cert.passed, cert.summary()
    # the bonds hold: every bond reaction strictly inside its shifted cone
    R = res.r.reshape(-1, 3)
    c = p.c
    bond = c > 0
    rn = R[bond, 0] + c[bond]
    assert (rn > 0).all() and (np.hypot(R[bond, 1], R[bond, 2]) < p.mu[bond] * rn).all()
    nsgs = lcpgrain.solve(p, method="nsgs", tol=1e-8, max_iter=max(res.iterations, 5000))
    assert not nsgs.converged and nsgs.error > 10 * res.error


def test_rounds_with_fragment_solves_then_tighter_coarse_tolerances(column):
    # at 1e-10 the bonds' own residual matters: the fragments get their own NSGS
    # (kept rigid, not released), then the condensed problem is solved again, tighter
    res = lcpgrain.solve(column, method="condensed", tol=1e-10)
    rounds = res.info["rounds"]
    assert len(rounds) >= 2 and rounds[0]["fixed"] >= 1 and res.info["released"] == 0
    assert rounds[1]["coarse_tol"] < rounds[0]["coarse_tol"]
    assert res.error <= rounds[0]["error"] and res.error < 1e-9


def test_weak_bonds_are_released_and_the_problem_still_solved(column):
    p0 = column
    p = ContactProblem(p0.W, p0.q, p0.mu, p0.c * 1e-2)   # bonds 100 x weaker: the plate breaks a grain
    res = lcpgrain.solve(p, method="condensed", tol=1e-6)
    assert res.converged, res.message
    assert res.info["released"] == 1 and res.info["condensed"] == 2
    cert = certificates(p, res.r, res.u, tol=1e-5)
    assert cert.passed, cert.summary()
    # a bond at the boundary of its cone somewhere: the released grain really breaks
    R = res.r.reshape(-1, 3)
    bond = p.c > 0
    rn = R[bond, 0] + p.c[bond]
    slack = np.minimum(rn, p.mu[bond] * rn - np.hypot(R[bond, 1], R[bond, 2]))
    assert slack.min() <= 1e-6 * p.c.max()


@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.3, 0.8, 1.5]))
@settings(max_examples=25)  # each example is a condensed solve to 1e-10
def test_random_cohesive_problems(seed, mu_hi):
    p = random_local_problem(m=10, mu_range=(0.0, mu_hi), cohesion=0.5, rank_deficit=seed % 4, seed=seed)
    res = lcpgrain.solve(p, method="condensed", tol=1e-10)
    assert res.converged, res.message
    cert = certificates(p, res.r, res.u, tol=1e-8)
    assert cert.passed, cert.summary()


def test_duplicate_contacts_are_merged_and_their_reaction_shared():
    p = random_local_problem(m=12, mu_range=(0.2, 0.6), rank_deficit=4, seed=2)
    a = 3
    idx = np.r_[np.arange(p.m), a, a]       # contact 3 twice more: the same constraint
    d = _dofs(idx)
    dup = ContactProblem(p.W.toarray()[np.ix_(d, d)], p.q[d], p.mu[idx])
    mg = _merge_duplicates(dup, 1e-8)
    assert mg.problem.m == p.m and mg.count[a] == 3 and (mg.group[[a, p.m, p.m + 1]] == a).all()
    assert np.array_equal(mg.problem.W.toarray(), p.W.toarray()) and np.array_equal(mg.problem.q, p.q)
    res = lcpgrain.solve(mg.problem, method="newton", tol=1e-12)
    assert res.converged
    r = mg.scatter(res.r)
    assert np.allclose(r[_dofs([a])], res.r[_dofs([a])] / 3) and np.array_equal(r[_dofs([p.m])], r[_dofs([a])])
    cert = certificates(dup, r, tol=1e-10)
    assert cert.passed, cert.summary()
    # not the same constraint: a different free velocity, friction or a bond
    for q2, mu2, c2 in [(1e-6, 0.0, None), (0.0, 0.1, None), (0.0, 0.0, 1e-3)]:
        q = dup.q.copy()
        q[3 * p.m] += q2
        mu = dup.mu.copy()
        mu[p.m] += mu2
        c = None if c2 is None else np.r_[np.zeros(p.m), c2, 0.0]
        mg = _merge_duplicates(ContactProblem(dup.W, q, mu, c), 1e-8)
        assert mg.problem.m == p.m + 1 and mg.count[a] == 2


def test_fragments_above_max_fragment_stay_whole(column):
    res = lcpgrain.solve(column, method="condensed", tol=1e-6, max_fragment=53)
    assert res.converged and res.info["fragments"] == 3 and res.info["condensed"] == 0
    assert res.info["rounds"][0]["coarse_contacts"] == column.m


def test_deterministic(column):
    a = lcpgrain.solve(column, method="condensed", tol=1e-8)
    b = lcpgrain.solve(column, method="condensed", tol=1e-8)
    assert np.array_equal(a.r, b.r) and a.iterations == b.iterations


def test_auto_condenses_bonded_problems_only_when_asked(column):
    res = lcpgrain.solve(column, method="auto", tol=1e-8, bonded="condensed")
    assert res.converged and res.method == "auto" and res.info["phases"][0][0] == "condensed"
    old = lcpgrain.solve(column, method="auto", tol=1e-8)  # default bonded="size": small, not condensed
    from lcpgrain.solvers.auto import Options
    assert column.m < Options().condense_above and old.info["phases"][0][0] == "nsgs"
    big = lcpgrain.solve(column, method="auto", tol=1e-8, condense_above=column.m)  # at the threshold: condensed
    assert big.info["phases"][0][0] == "condensed"
    g = granular_problem(n_bodies=60, seed=3).to_local()
    plain = lcpgrain.solve(g, method="auto", tol=1e-8)
    assert plain.info["phases"][0][0] == "nsgs"
    # without cohesion there is nothing to condense: the coarse method on the whole problem
    res = lcpgrain.solve(g, method="condensed", tol=1e-8, coarse="nsgs")
    ref = lcpgrain.solve(g, method="nsgs", tol=1e-8)
    assert res.info["fragments"] == 0 and np.array_equal(res.r, ref.r)


def test_iteration_cap_is_honoured(column):
    res = lcpgrain.solve(column, method="condensed", tol=1e-14, max_iter=7, coarse="nsgs")
    assert not res.converged and res.iterations <= 7


@pytest.mark.parametrize("kwargs, match", [
    (dict(coarse="condensed"), "coarse"),
    (dict(rounds=0), "rounds"),
    (dict(max_fragment=0), "max_fragment"),
    (dict(merge=1), "merge"),
    (dict(rank_tol=0.5), "rank_tol"),
    (dict(tighten=1.0), "tighten"),
    (dict(polish_sweeps=-1), "polish_sweeps"),
    (dict(coarse_fallback_check=0), "coarse_fallback_check"),
    (dict(body_form=1), "body_form"),
    (dict(bogus=1), "unknown option"),
])
def test_bad_options_raise(kwargs, match):
    p = ContactProblem(sp.eye(3), np.array([-1.0, 0.0, 0.0]), [0.3], [0.1])
    with pytest.raises(SolverOptionError, match=match):
        lcpgrain.solve(p, method="condensed", **kwargs)


def test_auto_bonded_option_is_checked():
    p = ContactProblem(sp.eye(3), np.array([-1.0, 0.0, 0.0]), [0.3], [0.1])
    with pytest.raises(SolverOptionError, match="bonded"):
        lcpgrain.solve(p, method="auto", bonded="newton")


def test_large_condensed_problems_get_the_coarse_nsgs_alone():
    # coarse_fallback_below: from that size the coarse auto's fallback (and its budget's rounds
    # of Newton restarts, 10-25 s a direction on the 850-grain oedometer) is left out
    import lcpgrain
    from lcpgrain.solvers import SolverOptionError
    from _column_scene import column_model
    from lcpgrain.dynamics.model import initial_state
    from lcpgrain.dynamics.step import step

    model = column_model("condensed", 1e-8)
    state = initial_state(model)
    for _ in range(2):
        state, rep = step(model, state, keep_problem=True)
    p = rep.problem
    small = lcpgrain.solve(p, method="condensed", tol=1e-8, coarse_fallback_below=1)
    full = lcpgrain.solve(p, method="condensed", tol=1e-8, coarse_fallback_below=None)
    assert {rd["coarse_method"] for rd in small.info["rounds"]} == {"nsgs"}
    assert {rd["coarse_method"] for rd in full.info["rounds"]} == {"auto"}
    assert small.status == full.status == "converged"
    assert np.abs(small.u - full.u).max() <= 1e-6 * np.abs(full.u).max()
    with pytest.raises(SolverOptionError, match="coarse_fallback_below"):
        lcpgrain.solve(p, method="condensed", tol=1e-8, coarse_fallback_below=0)
