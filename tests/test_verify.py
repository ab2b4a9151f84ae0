"""Certificates (lcpgrain.verify): each must accept exact solutions and catch what it is for."""
import numpy as np
import pytest
import scipy.sparse as sp

from lcpgrain import ContactProblem, GlobalContactProblem
from lcpgrain.verify import certificates, compare_reactions, condensed_view, is_positive_definite


def one_contact(W, q, mu, c=None):
    return ContactProblem(np.asarray(W, float), np.asarray(q, float), [mu], None if c is None else [c])


# exact solutions of one contact with W = I (u = r + q), worked out by hand
STICK = (np.eye(3), [-1.0, 0.2, 0.0], 0.5, [1.0, -0.2, 0.0])        # u = 0, ||r_t|| < mu r_n
SLIDE = (np.eye(3), [-1.0, 2.0, 0.0], 0.5, [1.0, -0.5, 0.0])        # u = (0, 1.5, 0), r_t = -mu r_n e_t
TAKEOFF = (np.eye(3), [1.0, 0.3, -0.2], 0.5, [0.0, 0.0, 0.0])       # r = 0, u_n > 0


@pytest.mark.parametrize("case", [STICK, SLIDE, TAKEOFF], ids=["stick", "slide", "take-off"])
def test_exact_solutions_pass(case):
    W, q, mu, r = case
    cert = certificates(one_contact(W, q, mu), np.array(r))
    assert cert.passed, cert.summary()
    assert cert.error < 1e-15 and cert.primal == 0 and cert.dual == 0 and cert.complementarity < 1e-15
    assert cert.velocity is None  # u not given: not checked


def test_primal_violation_caught():
    W, q, mu, _ = SLIDE
    p = one_contact(W, q, mu)
    r = np.array([1.0, -0.8, 0.0])  # ||r_t|| = 0.8 > mu r_n = 0.5
    cert = certificates(p, r, tol=1e-6)
    assert not cert.checks["primal"] and not cert.passed
    S = max(np.linalg.norm(q), np.linalg.norm(r), np.linalg.norm(p.velocity(r)))
    assert cert.primal == pytest.approx(0.3 / S)
    # a negative normal impulse without cohesion is outside the cone too
    assert not certificates(p, np.array([-0.1, 0.0, 0.0])).checks["primal"]


def test_dual_violation_is_approach_velocity():
    # u_hat in K_mu* reduces to u_n >= 0: r = 0 with q_n < 0 (penetration)
    p = one_contact(np.eye(3), [-0.5, 0.0, 0.0], 0.3)
    cert = certificates(p, np.zeros(3))
    assert not cert.checks["dual"]
    assert cert.dual == pytest.approx(0.5 / 0.5)      # u_hat = (-0.5, 0, 0): distance 0.5, S = 0.5
    assert cert.penetration == pytest.approx(1.0)
    assert cert.checks["primal"]
    # sliding while penetrating: u = (-d, 2, 0), u_hat = (0.6 - d, 2, 0) is d / sqrt(1 + mu^2) from K*
    d, mu = 0.1, 0.3
    p2 = one_contact(np.eye(3), [-d, 2.0, 0.0], mu)
    c2 = certificates(p2, np.zeros(3))
    S = np.hypot(d, 2.0)
    assert c2.penetration == pytest.approx(d / S)
    assert c2.dual == pytest.approx(d / np.sqrt(1 + mu ** 2) / S)


def test_complementarity_violation_caught():
    # r_n > 0 while the contact opens (u_n > 0): feasible on both sides, not complementary
    p = one_contact(np.eye(3), [1.0, 0.0, 0.0], 0.3)
    cert = certificates(p, np.array([0.5, 0.0, 0.0]))
    assert cert.checks["primal"] and cert.checks["dual"]
    assert not cert.checks["complementarity"] and not cert.checks["error"]


def test_velocity_check_when_u_given():
    W, q, mu, r = STICK
    p = one_contact(W, q, mu)
    r = np.array(r)
    assert certificates(p, r, u=p.velocity(r)).checks["velocity"]
    bad = certificates(p, r, u=p.velocity(r) + np.array([0.0, 1e-3, 0.0]))
    assert not bad.checks["velocity"] and not bad.passed


def test_cohesion_shift():
    # bonded contact pulled with u = 0: r_n = -0.6 > -c = -1 is admissible, r_n = -1.5 is not
    p = one_contact(np.eye(3), [0.6, 0.0, 0.0], 0.4, c=1.0)
    assert certificates(p, np.array([-0.6, 0.0, 0.0])).passed
    cert = certificates(p, np.array([-1.5, 0.0, 0.0]))
    assert not cert.checks["primal"]
    assert cert.normal_total == pytest.approx(-1.5)
    # tangential cohesion mu c: ||r_t|| <= mu (r_n + c)
    p2 = one_contact(np.eye(3), [0.0, 0.3, 0.0], 0.4, c=1.0)
    assert certificates(p2, np.array([0.0, -0.3, 0.0])).passed      # 0.3 <= 0.4 * 1
    assert not certificates(p2, np.array([0.0, -0.5, 0.0])).checks["primal"]


def test_certificates_of_a_global_problem_match_its_local_form():
    rng = np.random.default_rng(3)
    n, m = 12, 3
    M = sp.diags(rng.uniform(1, 2, n))
    H = sp.csr_matrix(rng.standard_normal((n, 3 * m)))
    g = GlobalContactProblem(M, H, rng.standard_normal(n), rng.standard_normal(3 * m), [0.3] * m)
    r = np.abs(rng.standard_normal(3 * m))
    a, b = certificates(g, r), certificates(g.to_local(), r)
    for name in ("primal", "dual", "complementarity", "error", "error_q", "normal_total"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-9, abs=1e-14)
    v = condensed_view(g)
    np.testing.assert_allclose(v.q, g.to_local().q, rtol=1e-12, atol=1e-14)


def test_compare_reactions_frictionless_pd_is_unique():
    W = np.diag([2.0, 1.0, 1.0, 3.0, 1.0, 1.0])
    p = ContactProblem(W, [-2.0, 0, 0, -3.0, 0, 0], [0.0, 0.0])
    r = np.array([1.0, 0, 0, 1.0, 0, 0])
    cmp = compare_reactions(p, r, r + 1e-9)
    assert cmp.unique and cmp.rel < 1e-8 and cmp.max_abs == pytest.approx(1e-9)
    assert compare_reactions(p, r, 1.1 * r).rel == pytest.approx(0.1 / 1.1)


def test_compare_reactions_refuses_with_friction_or_singular_Wnn():
    W = np.eye(6)
    with_friction = ContactProblem(W, np.zeros(6), [0.0, 0.3])
    cmp = compare_reactions(with_friction, np.zeros(6), np.ones(6))
    assert not cmp.unique and np.isnan(cmp.rel) and "certificates only" in cmp.message
    assert not (cmp.rel < 1e-6)  # a careless threshold test cannot pass
    J = np.zeros((1, 6))
    J[0, 0], J[0, 3] = 1.0, 1.0  # both normals see the same single dof: W_nn singular
    singular = ContactProblem(J.T @ J, np.zeros(6), [0.0, 0.0])
    cmp = compare_reactions(singular, np.zeros(6), np.ones(6))
    assert not cmp.unique and "not positive definite" in cmp.message


def test_is_positive_definite_dense_and_sparse_agree():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((40, 40))
    pd = sp.csr_matrix(A @ A.T + 40 * np.eye(40))
    J = rng.standard_normal((30, 40))
    psd = sp.csr_matrix(J.T @ J)  # rank 30 < 40
    for dense_max in (1000, 0):
        assert is_positive_definite(pd, dense_max=dense_max)[0]
        assert not is_positive_definite(psd, dense_max=dense_max)[0]
    indefinite = sp.diags([1.0, -1.0, 2.0])
    assert not is_positive_definite(indefinite, dense_max=0)[0]
    assert not is_positive_definite(indefinite)[0]
