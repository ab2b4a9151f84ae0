"""The error measure (lcpgrain.residual) and the problem objects (lcpgrain.problem)."""
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from lcpgrain import ContactProblem, GlobalContactProblem, ProblemError
from lcpgrain.generate import granular_problem
from lcpgrain.residual import fc3d_error, natural_map


def one_contact(W=np.eye(3), q=(1.0, 0.0, 0.0), mu=0.5, c=None):
    return ContactProblem(W, np.array(q, float), [mu], None if c is None else [c])


def test_take_off_solution_has_zero_error():
    p = one_contact(q=(1.0, 0.3, 0.0))
    assert fc3d_error(p, np.zeros(3)) == (0.0, 0.0)


def test_stick_solution_has_zero_error():
    # u = r + q = 0 with r = -q inside the cone
    p = one_contact(q=(-1.0, 0.2, 0.1))
    err, err_q = fc3d_error(p, np.array([1.0, -0.2, -0.1]))
    assert err == pytest.approx(0.0, abs=1e-16) and err_q == pytest.approx(0.0, abs=1e-16)


def test_slide_solution_has_zero_error():
    # W = I, q = (-1, 2, 0), mu = 0.5: r = (1, -0.5, 0), u = (0, 1.5, 0) slides
    p = one_contact(q=(-1.0, 2.0, 0.0))
    r = np.array([1.0, -0.5, 0.0])
    assert fc3d_error(p, r)[0] == pytest.approx(0.0, abs=1e-16)


def test_wrong_solution_error_value_and_both_normalisations():
    p = one_contact(q=(-1.0, 0.0, 0.0), mu=0.0)
    r = np.zeros(3)  # u = q, u_n = -1 < 0 with r = 0: violates Signorini
    # e = r - P(r - u_hat) = 0 - P(1, 0, 0) = -(1, 0, 0): ||e|| = 1
    err, err_q = fc3d_error(p, r)
    assert err == pytest.approx(1.0) and err_q == pytest.approx(1.0)
    # scale by max(|q|, |r|, |u|): with r large the first normalisation shrinks, not the second
    r = np.array([10.0, 0.0, 0.0])  # u = (9, 0, 0), e = 10 - P(10 - 9) = 9
    err, err_q = fc3d_error(p, r)
    assert err == pytest.approx(9.0 / 10.0) and err_q == pytest.approx(9.0)


def test_cohesive_contact_measured_on_shifted_reaction():
    # pulled apart less than its cohesion: r_n = -0.5 with c = 1 keeps u = 0
    p = one_contact(q=(0.5, 0.0, 0.0), c=1.0)
    assert fc3d_error(p, np.array([-0.5, 0.0, 0.0]))[0] == pytest.approx(0.0, abs=1e-16)
    # the same reaction without cohesion is wrong
    p0 = one_contact(q=(0.5, 0.0, 0.0))
    assert fc3d_error(p0, np.array([-0.5, 0.0, 0.0]))[0] > 0.1


def test_natural_map_locates_the_failing_contact():
    W = sp.eye(6)
    p = ContactProblem(W, np.array([1.0, 0, 0, -1.0, 0, 0]), [0.3, 0.3])
    e = natural_map(p, np.zeros(6))
    assert e[0] == 0.0 and e[1] > 0.5


@pytest.mark.parametrize("field, kwargs, match", [
    ("q", dict(q=np.ones(4)), "multiple of 3"),
    ("W", dict(W=np.eye(6)), "shape"),
    ("mu", dict(mu=[-0.1]), "negative"),
    ("cohesion", dict(cohesion=[-1.0]), "negative"),
    ("q", dict(q=np.array([np.nan, 0, 0])), "non-finite"),
    ("W", dict(W=np.diag([1.0, np.inf, 1.0])), "non-finite"),
    ("mu", dict(mu=[0.1, 0.2]), "entries"),
])
def test_validation_names_the_field(field, kwargs, match):
    base = dict(W=np.eye(3), q=np.ones(3), mu=[0.3], cohesion=None)
    base.update(kwargs)
    with pytest.raises(ProblemError, match=match) as exc:
        ContactProblem(base["W"], base["q"], base["mu"], base["cohesion"], source="f.hdf5")
    assert field in str(exc.value) and "f.hdf5" in str(exc.value)


def test_zero_cohesion_is_left_out_and_asymmetry_reported():
    W = np.eye(3)
    W[0, 1] = 0.1
    p = ContactProblem(W, np.ones(3), [0.3], [0.0])
    assert p.cohesion is None and p.c.tolist() == [0.0]
    assert p.asymmetry == pytest.approx(np.sqrt(2 * 0.01) / np.linalg.norm(W), rel=1e-12)


def test_global_to_local_matches_dense_condensation():
    g = granular_problem(n_bodies=30, seed=3)
    p = g.to_local()
    Minv = np.linalg.inv(g.M.toarray())
    H = g.H.toarray()
    assert np.allclose(p.W.toarray(), H.T @ Minv @ H, rtol=1e-12, atol=1e-12 * np.abs(p.W).max())
    assert np.allclose(p.q, H.T @ Minv @ g.f + g.w, rtol=1e-12, atol=1e-12)


def test_global_to_local_general_sparse_mass_by_factorisation():
    rng = np.random.default_rng(0)
    n, m = 300, 20
    A = sp.random(n, n, density=0.02, random_state=1)
    M = (A @ A.T + sp.eye(n) * 5 + sp.diags(np.ones(n - 1), 1) + sp.diags(np.ones(n - 1), -1)).tocsr()
    H = sp.random(n, 3 * m, density=0.05, random_state=2).tocsr()
    g = GlobalContactProblem(M, H, rng.normal(size=n), rng.normal(size=3 * m), np.full(m, 0.3))
    assert g._solver[0] == "lu"  # one component larger than the block limit
    p = g.to_local()
    Minv = np.linalg.inv(M.toarray())
    assert np.allclose(p.W.toarray(), H.T.toarray() @ Minv @ H.toarray(), atol=1e-10)


def test_upper_triangle_mass_is_symmetrised_with_a_warning():
    M = sp.csr_matrix(np.array([[2.0, 1.0], [1.0, 3.0]]))
    U = sp.triu(M)
    with pytest.warns(UserWarning, match="upper triangle"):
        S, flagged = GlobalContactProblem.symmetrise_upper(U)
    assert flagged and np.array_equal(S.toarray(), M.toarray())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        S2, flagged2 = GlobalContactProblem.symmetrise_upper(M)
    assert not flagged2


def test_singular_mass_raises():
    M = sp.diags([1.0, 0.0, 1.0]).tocsr()
    with pytest.raises(ProblemError, match="'M'"):
        GlobalContactProblem(M, sp.eye(3, 3).tocsr(), np.ones(3), np.zeros(3), [0.3])
