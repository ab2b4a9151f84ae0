"""method="cvxpy": the independent third opinion on small problems."""
import numpy as np
import pytest
import scipy.sparse as sp

pytest.importorskip("cvxpy", reason="cvxpy is an optional dependency (pip install lcpgrain[cvxpy])")

import lcpgrain  # noqa: E402
from lcpgrain import ContactProblem  # noqa: E402
from lcpgrain.solvers import SolverOptionError  # noqa: E402
from lcpgrain.verify import certificates, compare_reactions  # noqa: E402


@pytest.mark.parametrize("q, mu, c, r_exact", [
    ([-1.0, 0.2, 0.0], 0.5, 0.0, [1.0, -0.2, 0.0]),     # stick
    ([-1.0, 1.2, -1.6], 0.5, 0.0, [1.0, -0.3, 0.4]),    # slide
    ([1.0, 0.3, -0.2], 0.5, 0.0, [0.0, 0.0, 0.0]),      # take-off
    ([0.6, 0.0, 0.0], 0.4, 1.0, [-0.6, 0.0, 0.0]),      # bonded, pulled below its cohesion
    ([1.6, 0.0, 0.0], 0.4, 1.0, [-1.0, 0.0, 0.0]),      # pulled beyond: opens at r_n = -c
    ([-2.0, 1.0, 1.0], 0.0, 0.0, [2.0, 0.0, 0.0]),      # frictionless
], ids=["stick", "slide", "take-off", "bonded", "broken", "frictionless"])
def test_one_contact_exact(q, mu, c, r_exact):
    p = ContactProblem(np.eye(3), q, [mu], [c])
    res = lcpgrain.solve(p, method="cvxpy", tol=1e-9)
    assert res.converged, res.message
    np.testing.assert_allclose(res.r, r_exact, atol=1e-7)
    assert res.method == "cvxpy" and res.info["outer"]


def test_small_friction_problem_passes_certificates():
    rng = np.random.default_rng(11)
    m = 8
    J = rng.standard_normal((30, 3 * m))
    mu = rng.uniform(0.1, 1.0, m)
    u0 = rng.standard_normal((m, 3))
    u0[:, 0] = mu * np.hypot(u0[:, 1], u0[:, 2]) + 0.2
    q = J.T @ rng.standard_normal(30) + u0.ravel()
    p = ContactProblem(J.T @ J, q, mu)
    res = lcpgrain.solve(p, method="cvxpy", tol=1e-7)
    assert res.converged, res.message
    assert certificates(p, res.r, tol=1e-7).passed


def test_frictionless_agrees_with_clarabel():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((40, 30))
    p = ContactProblem(J.T @ J, rng.standard_normal(30), np.zeros(10), rng.uniform(0, 0.3, 10))
    a = lcpgrain.solve(p, method="cvxpy", tol=1e-9)
    b = lcpgrain.solve(p, method="clarabel", tol=1e-9)
    cmp = compare_reactions(p, a.r, b.r)
    assert cmp.unique and cmp.rel < 1e-6, cmp.message


def test_too_large_or_unknown_solver_raises():
    m = 501
    big = ContactProblem(sp.identity(3 * m, format="csr"), -np.ones(3 * m), np.zeros(m))
    with pytest.raises(SolverOptionError, match="max_contacts"):
        lcpgrain.solve(big, method="cvxpy")
    small = ContactProblem(np.eye(3), [-1.0, 0, 0], [0.3])
    with pytest.raises(SolverOptionError, match="not installed"):
        lcpgrain.solve(small, method="cvxpy", solver="NO_SUCH_SOLVER")
    with pytest.raises(SolverOptionError, match="unknown option"):
        lcpgrain.solve(small, method="cvxpy", tolerance=1e-3)
