"""W's factored (body) form: what the assembly and the condensation attach, and NSGS sweeping in it."""
import numpy as np
import pytest

from lcpgrain.dynamics.model import initial_state
from lcpgrain.dynamics.step import step
from lcpgrain.problem import BodyForm, ContactProblem, GlobalContactProblem, ProblemError
from lcpgrain.residual import fc3d_error
from lcpgrain.solvers import SolverOptionError
from lcpgrain.solvers.condensed import fragments, solve_condensed
from lcpgrain.solvers.condensed._clusters import coarse_from_clusters as _coarse_from_clusters
from lcpgrain.solvers.condensed._clusters import form_matches as _matches
from lcpgrain.solvers.condensed._clusters import rigid_clusters as _clusters
from lcpgrain.solvers.condensed._coarse import coarse_problem as _coarse_problem
from lcpgrain.solvers.condensed._merge import merge_duplicates as _merge_duplicates
from lcpgrain.solvers.condensed._rounds import condense as _condense
from lcpgrain.solvers.nsgs import solve_nsgs

from _column_scene import column_model


@pytest.fixture(scope="module")
def column():
    """Step 2 of the bonded column (3 breakable grains, a force-driven plate): 186 contacts."""
    model = column_model("newton", 1e-10)
    state = initial_state(model)
    for _ in range(2):
        state, rep = step(model, state, keep_problem=True)
    return rep.problem


def _rel(A, B):
    A = A.toarray() if hasattr(A, "toarray") else np.asarray(A)
    B = B.toarray() if hasattr(B, "toarray") else np.asarray(B)
    return float(np.abs(A - B).max() / np.abs(B).max())


def _scipy_delassus(bf):
    """J (M^-1 J^T) from the factors with scipy's sparse product (the reference)."""
    import scipy.sparse as sp

    m, nn = bf.m, bf.n_nodes
    rows, cols, J, Y = [], [], [], []
    for s in range(2):
        on = np.flatnonzero(bf.node[:, s] >= 0)
        r = (3 * on[:, None] + np.arange(3)[None, :]).reshape(-1)
        c = (6 * bf.node[on, s][:, None] + np.arange(6)[None, :])
        rows.append(np.repeat(r, 6))
        cols.append(np.repeat(c, 3, axis=0).reshape(-1))
        J.append(bf.G[on, s].reshape(-1))
        Y.append(bf.X[on, s].reshape(-1))
    rr, cc = np.concatenate(rows), np.concatenate(cols)
    Jm = sp.csr_matrix((np.concatenate(J), (rr, cc)), shape=(3 * m, 6 * nn))
    Xm = sp.csr_matrix((np.concatenate(Y), (rr, cc)), shape=(3 * m, 6 * nn))
    return (Jm @ Xm.T).tocsr()


def test_the_assembly_attaches_the_factors_of_W(column):
    bf = column.body_form
    assert bf is not None and bf.m == column.m and bf.rigid is not None
    # nodes: 36 tetrahedra, then the plate's one dof
    assert bf.n_nodes == 37
    assert _rel(_scipy_delassus(bf), column.W) <= 1e-14
    assert (bf.delassus() != column.W).nnz == 0
    again = bf.to_problem(column.q, column.mu, column.cohesion, column.ids)
    assert again.body_form is bf and (again.W != column.W).nnz == 0
    for x, y in zip(again.split_blocks, column.split_blocks):
        assert np.array_equal(x, y)
    B = column.blocks
    assert _rel(bf.diagonal(), B.data[B.diag]) <= 1e-14


def _sweeps(problem, n, **kw):
    r0 = np.zeros(3 * problem.m)
    return solve_nsgs(problem, tol=0.0, max_iter=n, r0=r0, time_limit=None, history=False, stall_sweeps=10 ** 6,
                      **kw)


@pytest.mark.parametrize("kw", [{}, {"anderson": 5}, {"omega": 1.3, "order": "symmetric"}])
def test_nsgs_in_the_body_form_is_the_same_iteration(column, kw):
    a = _sweeps(column, 40, body_form=False, **kw)
    b = _sweeps(column, 40, body_form=True, **kw)
    assert a.iterations == b.iterations == 40
    assert np.abs(a.r - b.r).max() <= 1e-9 * np.abs(a.r).max()
    assert b.error == pytest.approx(a.error, rel=1e-6)
    # it converges as the explicit sweep does (same problem, same tolerance)
    c = solve_nsgs(column, tol=1e-6, max_iter=20000, r0=None, time_limit=None, history=False, body_form=True, **kw)
    d = solve_nsgs(column, tol=1e-6, max_iter=20000, r0=None, time_limit=None, history=False, body_form=False, **kw)
    assert c.converged == d.converged
    assert abs(c.iterations - d.iterations) <= 0.1 * d.iterations + 5


def test_frictionless_rows_in_the_body_form(column):
    p = ContactProblem(column.W, column.q, np.zeros(column.m), column.cohesion, body_form=column.body_form)
    a = _sweeps(p, 30, body_form=False)
    b = _sweeps(p, 30, body_form=True)
    assert np.abs(a.r - b.r).max() <= 1e-9 * np.abs(a.r).max()
    assert np.all(b.r.reshape(-1, 3)[:, 1:] == 0.0)


def _condensed_both_ways(problem):
    groups = fragments(problem)
    frs, condensed = _condense(problem, groups, 1e-10)
    E, coarse, internal = _coarse_problem(problem, frs, condensed)
    cl, _ = _clusters(problem.body_form, frs, condensed)
    return frs, condensed, (E, coarse, internal), cl


def test_the_condensed_problem_on_the_clusters_is_S(column):
    frs, condensed, (E, S, internal), cl = _condensed_both_ways(column)
    assert not internal.any() and cl is not None
    E2, C, internal2, none = _coarse_from_clusters(column, frs, condensed, cl)
    assert np.array_equal(E, E2) and np.array_equal(internal, internal2) and none is None
    # 3 clusters (the grains) and the plate
    assert C.body_form.n_nodes == 4
    assert _rel(C.W, S.W) <= 1e-10
    assert _rel(C.body_form.delassus(), S.W) <= 1e-10
    assert _rel(C.q, S.q) <= 1e-12
    # merged on the factors, then assembled: the same groups and merged problem as S's merge
    mS = _merge_duplicates(S, 1e-8)
    _, Cm, _, mC = _coarse_from_clusters(column, frs, condensed, cl, 1e-8)
    assert mS is not None and mC is not None and mC.problem is Cm
    assert np.array_equal(mS.group, mC.group) and np.array_equal(mS.count, mC.count)
    assert _rel(Cm.W, mS.problem.W) <= 1e-10 and _rel(Cm.body_form.delassus(), mS.problem.W) <= 1e-10
    assert _rel(Cm.q, mS.problem.q) <= 1e-12


def test_the_global_form_of_the_factors_gives_back_W_and_q(column):
    """H^T M^-1 H from the node masses equals W: the engine's problem (bodies and the force-driven
    plate's one dof) and the condensed problem on the clusters."""
    frs, condensed, _, cl = _condensed_both_ways(column)
    _, C, _, _ = _coarse_from_clusters(column, frs, condensed, cl)
    for p in (column, C):
        g = GlobalContactProblem.from_body_form(p)
        assert g.local_form() is p                          # W is not formed again
        assert g.M.shape == (6 * p.body_form.minv.shape[0],) * 2
        assert _rel(g.to_local().W, p.W) <= 1e-12
        assert _rel(g.to_local().q, p.q) <= 1e-15
    assert C.body_form.minv.shape[0] == 4                    # 3 clusters and the plate
    with pytest.raises(ProblemError, match="without node masses"):
        GlobalContactProblem.from_body_form(ContactProblem(C.W, C.q, C.mu, C.cohesion, body_form=BodyForm(C.body_form.node, C.body_form.G, C.body_form.X)))
    bad = C.body_form.minv.copy()
    bad[0, 3, 3] = -1.0
    with pytest.raises(ProblemError, match="node 0's inverse mass block is not positive definite"):
        GlobalContactProblem.from_body_form(ContactProblem(C.W, C.q, C.mu, C.cohesion, body_form=BodyForm(C.body_form.node, C.body_form.G, C.body_form.X, minv=bad)))
    with pytest.raises(ProblemError, match="minv must be"):
        BodyForm(C.body_form.node, C.body_form.G, C.body_form.X, minv=bad[:2])


def test_clarabel_solves_a_local_problem_in_its_global_form(column):
    import lcpgrain

    # the global SOCP stalls at 2e-7 on this bonded step, its floor at tol 1e-7's inner tolerances
    # (1e-13; docs/tuning.md, "Clarabel"); the local one converges
    glob = lcpgrain.solve(column, method="clarabel", tol=1e-7, form="global")
    loc = lcpgrain.solve(column, method="clarabel", tol=1e-7, form="local")
    assert glob.info["form"] == "global" and loc.info["form"] == "local"
    assert glob.error <= 1e-6 and loc.converged
    assert fc3d_error(column, glob.r)[0] == pytest.approx(glob.error, rel=1e-8)   # on the local problem itself
    # the same solve as on the global problem built by hand
    by_hand = lcpgrain.solve(GlobalContactProblem.from_body_form(column), method="clarabel", tol=1e-7, form="global")
    assert np.array_equal(by_hand.r, glob.r)
    bare = ContactProblem(column.W, column.q, column.mu, column.cohesion)
    with pytest.raises(SolverOptionError, match="form='global' needs"):
        lcpgrain.solve(bare, method="clarabel", tol=1e-7, form="global")


def test_a_contact_inside_a_cluster_is_internal(column):
    frs, condensed, _, cl = _condensed_both_ways(column)
    # a contact of E (the plate's) made to join two tetrahedra of grain 0: both slots in one cluster
    E, C, internal, _ = _coarse_from_clusters(column, frs, condensed, cl)
    bf = column.body_form
    nodes = np.unique(bf.node[frs[0].F])
    node = bf.node.copy()
    node[E[0]] = nodes[:2]
    fake = ContactProblem(column.W, column.q, column.mu, column.cohesion, column.ids,
                          split_blocks=column.split_blocks, body_form=BodyForm(node, bf.G, bf.X, rigid=bf.rigid))
    _, _, internal, _ = _coarse_from_clusters(fake, frs, condensed, _clusters(fake.body_form, frs, condensed)[0])
    assert internal[0] and internal.sum() == 1


def test_a_fragment_that_is_not_rigid_gets_no_cluster(column):
    frs, condensed, _, _ = _condensed_both_ways(column)
    cl, bad = _clusters(column.body_form, frs, condensed)
    assert bad == [] and cl.nc == 3
    frs[1].rank -= 1          # as if its bonds left a hinge: W_FF of rank 6 n - 7
    cl, bad = _clusters(column.body_form, frs, condensed)
    assert bad == [1] and cl.nc == 2 and not np.any(cl.clus[np.unique(column.body_form.node[frs[1].F])] >= 0)


def test_a_hinged_fragment_is_solved_uncondensed(column, monkeypatch):
    # partial breakage can leave a grain whose bonds do not hold it rigid (one of 850 at
    # 2.4 % strain in the oedometer): it is not condensed, its bonds are solved in E
    import lcpgrain.solvers.condensed._rounds as C

    real = C.condense

    def hinged(*args, **kw):
        frs, condensed = real(*args, **kw)
        frs[1].rank -= 1
        return frs, condensed

    monkeypatch.setattr(C, "condense", hinged)
    res = solve_condensed(column, tol=1e-8, max_iter=None, r0=None, time_limit=None, history=False)
    assert res.converged and res.error <= 1e-8
    assert res.info["body_form"] and res.info["non_rigid"] == 1 and res.info["condensed"] == 2
    n_bonds = int((column.c > 0).sum())
    assert res.info["rounds"][0]["coarse_contacts"] > n_bonds // 3   # the hinged grain's bond points are in E


def test_factors_that_do_not_match_W_are_not_used(column):
    assert _matches(column)
    bf = column.body_form
    for wrong in (BodyForm(bf.node, bf.G, 1.001 * bf.X, rigid=bf.rigid), BodyForm(bf.node, bf.G, bf.X)):
        p = ContactProblem(column.W, column.q, column.mu, column.cohesion, column.ids,
                           split_blocks=column.split_blocks, body_form=wrong)
        assert not _matches(p)
        res = solve_condensed(p, tol=1e-8, max_iter=None, r0=None, time_limit=None, history=False)
        assert res.converged and res.info["body_form"] is False


@pytest.mark.parametrize("on", [False, True])
def test_condensed_solve_with_and_without_the_cluster_form(column, on):
    res = solve_condensed(column, tol=1e-8, max_iter=None, r0=None, time_limit=None, history=False, body_form=on)
    assert res.converged and res.error <= 1e-8
    assert res.info["body_form"] is on


def test_bad_body_forms_raise(column):
    bf = column.body_form
    with pytest.raises(ProblemError, match="node must be"):
        BodyForm(bf.node[:, 0], bf.G, bf.X)
    with pytest.raises(ProblemError, match="G must be"):
        BodyForm(bf.node, bf.G[:, :, :2], bf.X)
    with pytest.raises(ProblemError, match="X has non-finite"):
        BodyForm(bf.node, bf.G, np.full_like(bf.X, np.nan))
    with pytest.raises(ProblemError, match="rigid must be"):
        BodyForm(bf.node, bf.G, bf.X, rigid=(bf.rigid[0], bf.rigid[1], bf.rigid[2][:-1], bf.rigid[3]))
    with pytest.raises(ProblemError, match="has 10 contacts"):
        ContactProblem(column.W, column.q, column.mu, column.cohesion, body_form=bf.take(np.arange(10)))
    with pytest.raises(ProblemError, match="must be a BodyForm"):
        ContactProblem(column.W, column.q, column.mu, column.cohesion, body_form="factors")
    with pytest.raises(ProblemError, match="split_blocks"):
        ContactProblem(column.W, column.q, column.mu, column.cohesion, split_blocks=column.split_blocks[:4])
    with pytest.raises(SolverOptionError, match="option 'body_form' of method 'nsgs' must be a bool"):
        solve_nsgs(column, tol=1e-6, max_iter=10, r0=None, time_limit=None, history=False, body_form=1)


def test_fragments_split_at_hinges_keep_partly_broken_faces_inside_a_rigid_piece():
    from lcpgrain.solvers.condensed._clusters import rigid_groups as _rigid_groups

    # tetrahedra 0-1-2 held by full faces (3 points a pair), a partly broken face 0-2 inside
    # that piece (2 points), tetrahedron 3 hanging by a partly broken face 2-3 (a hinge),
    # and a second group whose faces are all full
    pairs = [(0, 1)] * 3 + [(1, 2)] * 3 + [(0, 2)] * 2 + [(2, 3)] * 2 + [(5, 6)] * 3
    node = np.array(pairs, dtype=np.int64)
    groups = [np.arange(10), np.arange(10, 13)]
    out = _rigid_groups(node, groups)
    assert len(out) == 2
    assert np.array_equal(out[0], np.arange(8))          # the hinge's 2 points are left out
    assert np.array_equal(out[1], np.arange(10, 13))     # untouched
    # a hinge between two full pieces: two groups
    node2 = np.array([(0, 1)] * 3 + [(1, 2)] * 1 + [(2, 3)] * 3, dtype=np.int64)
    out2 = _rigid_groups(node2, [np.arange(7)])
    assert [g.tolist() for g in out2] == [[0, 1, 2], [4, 5, 6]]
