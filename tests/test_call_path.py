"""The short paths of one solve call give the general paths' answers, bit for bit.

Covered: the block views of W built by kernels (against scipy's BSR conversion),
NSGS on a problem whose work arrays are kept (against a new problem object), solve's
quick argument check (against the full one), a global problem's kept local form
(against ``to_local``), and ``to_local`` itself against a dense H^T M^-1 H.
"""
import copy
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

import lcpgrain
from lcpgrain.generate import granular_problem, random_local_problem
from lcpgrain.problem import ContactProblem, GlobalContactProblem
from lcpgrain.solvers import SolveResult


def _bits(res):
    """What must not change: r, u, errors, iterations, status, message, history's errors, info."""
    return (res.r.tobytes(), res.u.tobytes(), repr(res.error), repr(res.error_q), res.iterations, res.status,
            res.message, [e for _, e in res.history], repr(res.info))


def _bsr_views(p):
    """blocks and split_blocks as scipy's BSR conversion gives them (the reference)."""
    B = sp.bsr_matrix(p.W, blocksize=(3, 3))
    B.sort_indices()
    m = p.m
    indptr, indices = B.indptr.astype(np.int64), B.indices.astype(np.int64)
    data = np.ascontiguousarray(B.data, dtype=np.float64)
    rows = np.repeat(np.arange(m), np.diff(indptr))
    diag = np.full(m, -1, dtype=np.int64)
    on = np.flatnonzero(indices == rows)
    diag[rows[on]] = on
    off = indices != rows
    ip = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows[off], minlength=m), out=ip[1:])
    dblocks = np.zeros((m, 3, 3))
    dblocks[diag >= 0] = data[diag[diag >= 0]]
    return (indptr, indices, data, diag), (ip, indices[off], data[off], dblocks, diag >= 0)


def _same_arrays(a, b):
    return all(x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes() for x, y in zip(a, b))


def _odd_problem():
    """A W with a stored zero, a -0.0, a contact without a diagonal block and an asymmetric pattern."""
    W = sp.csr_matrix((np.array([1.0, 0.0, -0.0, 2.0, 3.0, -4.0]),
                       (np.array([0, 0, 3, 4, 7, 8]), np.array([0, 5, 1, 4, 2, 8]))), shape=(12, 12))
    return ContactProblem(W, np.ones(12), np.full(4, 0.3))


@pytest.mark.parametrize("p", [random_local_problem(m, seed=s, rank_deficit=d) for m, s, d in
                               ((1, 0, 0), (2, 1, 0), (5, 2, 2), (30, 3, 0), (30, 4, 5))]
                         + [granular_problem(40, seed=2).to_local(), _odd_problem()])
def test_block_views_are_those_of_the_bsr_conversion(p):
    ref_blocks, ref_split = _bsr_views(p)
    B = p.blocks
    assert _same_arrays((B.indptr, B.indices, B.data, B.diag), ref_blocks)
    assert _same_arrays(p.split_blocks, ref_split)


def test_the_odd_problem_has_what_it_tests():
    p = _odd_problem()
    B = p.blocks
    # the stored zero at (0, 5) makes block (0, 1); contact 3 has no block at all
    assert B.indptr.tolist() == [0, 2, 4, 6, 6] and B.indices.tolist() == [0, 1, 0, 1, 0, 2]
    assert B.diag.tolist() == [0, 3, 5, -1] and p.split_blocks[4].tolist() == [True, True, True, False]


_RUNS = [("auto", {}), ("nsgs", {}), ("nsgs", {"history": False}), ("nsgs", {"anderson": 3}),
         ("nsgs", {"omega": 0.8, "order": "symmetric"}), ("prox", {}), ("nsgs", {"max_iter": 2})]


@pytest.mark.parametrize("m,seed", [(1, 1), (2, 1), (5, 1), (12, 3)])
def test_kept_work_arrays_give_a_new_problems_answer(m, seed):
    p = random_local_problem(m, seed=seed, cohesion=0.3 if m == 12 else 0.0)
    for method, kw in _RUNS + _RUNS[::-1]:     # alternating methods and Anderson memories on one object
        fresh = ContactProblem(p.W, p.q, p.mu, p.cohesion)
        assert _bits(lcpgrain.solve(p, method=method, **kw)) == _bits(lcpgrain.solve(fresh, method=method, **kw))


def test_the_quick_argument_check_gives_the_full_checks_answer():
    p = random_local_problem(5, seed=1)
    quick = lcpgrain.solve(p, method="nsgs", tol=1e-8)
    full = lcpgrain.solve(p, method="nsgs", tol=np.float64(1e-8), history=np.bool_(True))  # not the quick path
    assert _bits(quick) == _bits(full)
    assert _bits(lcpgrain.solve(p, tol=1e-8)) == _bits(lcpgrain.solve(p, tol=np.float64(1e-8)))


@pytest.mark.parametrize("g", [granular_problem(8, seed=1), granular_problem(30, seed=4, cohesion=1e-3,
                                                                             cohesive_fraction=0.4)])
def test_a_global_problems_kept_local_form_gives_to_locals_answer(g):
    for method in ("auto", "nsgs", "auto"):
        first = lcpgrain.solve(g, method=method)
        again = lcpgrain.solve(g, method=method)   # the kept local form
        ref = lcpgrain.solve(g.to_local(), method=method)
        assert _bits(first) == _bits(again) == _bits(ref)
    assert g.local_form() is g.local_form()


def test_the_kept_local_form_follows_f_w_and_mu():
    g = granular_problem(10, seed=3)
    lcpgrain.solve(g)
    g.f[:5] *= 1.5
    g.w[0] += 1e-3
    L = g.local_form()
    assert L.q.tobytes() == g.to_local().q.tobytes()
    assert _bits(lcpgrain.solve(g)) == _bits(lcpgrain.solve(g.to_local()))
    g.mu[:] = 0.2
    assert _bits(lcpgrain.solve(g)) == _bits(lcpgrain.solve(g.to_local()))


def test_a_copied_problem_comes_back_without_its_kept_data():
    g = granular_problem(6, seed=2)
    ref = lcpgrain.solve(g)
    assert "local" in g._derived
    for h in (pickle.loads(pickle.dumps(g)), copy.deepcopy(g)):
        assert len(h._derived) == 0
        assert _bits(lcpgrain.solve(h)) == _bits(ref)


def _global(M, rng, m, *, upper=False):
    n = M.shape[0]
    H = sp.random(n, 3 * m, density=min(1.0, 12.0 / n), random_state=rng, format="csr")
    H = H + sp.csr_matrix((np.ones(3 * m), (rng.integers(0, n, 3 * m), np.arange(3 * m))), shape=(n, 3 * m))
    if upper:
        M, was_upper = GlobalContactProblem.symmetrise_upper(sp.triu(M).tocsr())
        assert was_upper
    return GlobalContactProblem(M, H, rng.normal(size=n), rng.normal(size=3 * m), rng.uniform(0.1, 0.9, m))


def _spd_blocks(rng, sizes):
    blocks = []
    for k in sizes:
        A = rng.normal(size=(k, k))
        blocks.append(A @ A.T + k * np.eye(k))
    return sp.block_diag(blocks, format="csr")


def _connected_spd(rng, n):
    A = sp.random(n, n, density=4.0 / n, random_state=rng)
    band = sp.diags([np.full(n - 1, 0.3), rng.uniform(2, 3, n), np.full(n - 1, 0.3)], [-1, 0, 1])
    return (A @ A.T + band).tocsr()


@pytest.mark.filterwarnings("ignore:.*upper triangle")
@pytest.mark.parametrize("kind", ["diagonal", "blocks of 6", "blocks of 1 to 40", "upper triangle of blocks",
                                  "connected, 300 dofs (LU)", "upper triangle, connected (LU)"])
def test_to_local_is_the_dense_condensation(kind):
    rng = np.random.default_rng(7)
    if kind == "diagonal":
        g = _global(sp.diags(rng.uniform(1, 3, 30)).tocsr(), rng, 7)
    elif kind == "blocks of 6":
        g = _global(_spd_blocks(rng, [6] * 8), rng, 9)
    elif kind == "blocks of 1 to 40":
        g = _global(_spd_blocks(rng, [1, 5, 40, 12, 3]), rng, 11)
    elif kind == "upper triangle of blocks":
        g = _global(_spd_blocks(rng, [6, 9, 6]), rng, 5, upper=True)
    elif kind == "connected, 300 dofs (LU)":
        g = _global(_connected_spd(rng, 300), rng, 20)
    else:
        g = _global(_connected_spd(rng, 280), rng, 15, upper=True)
    assert g._solver[0] == ("lu" if "LU" in kind else "blocks")
    Md, Hd = g.M.toarray(), g.H.toarray()
    W_ref = Hd.T @ np.linalg.solve(Md, Hd)
    q_ref = Hd.T @ np.linalg.solve(Md, g.f) + g.w
    L = g.to_local()
    assert np.abs(L.W.toarray() - W_ref).max() <= 1e-13 * np.abs(W_ref).max()
    assert np.abs(L.q - q_ref).max() <= 1e-13 * np.abs(q_ref).max()
    assert L.q.tobytes() == (g.H.T @ g.free_velocity() + g.w).tobytes()


def test_the_message_is_the_formatted_text():
    p = random_local_problem(5, seed=1)
    res = lcpgrain.solve(p, method="nsgs")
    assert res.iterations > 3 and res.message == f"converged to {res.error:.2e} <= tol {1e-8:.1e} in {res.iterations} iterations"
    assert f"message={res.message!r}" in repr(res)
    res = lcpgrain.solve(p, method="nsgs", tol=1e-300, max_iter=3)
    text = f"not converged: error {res.error:.2e} > tol {1e-300:.1e} after 3 iterations"
    assert pickle.loads(pickle.dumps(res)).message == text and res.message == text
    res.message = "mine"
    assert res.message == "mine" and res.scalars()["message"] == "mine"
    with pytest.raises(TypeError):
        SolveResult(np.zeros(3), np.zeros(3), 0.0, 0.0, 0, True, "converged")   # message is required
