"""Cone projection and De Saxcé's modified velocity (lcpgrain.laws)."""
import numpy as np
import pytest
from hypothesis import given, strategies as st

from lcpgrain.laws import in_cone, modified_velocity, project_cone

vec = st.tuples(*[st.floats(-1e3, 1e3, allow_nan=False)] * 3).map(np.array)
mus = st.floats(0.0, 5.0)


def test_inside_cone_is_fixed():
    x = np.array([2.0, 0.3, -0.4])
    assert np.array_equal(project_cone(x, 0.5), x)


def test_polar_cone_goes_to_zero():
    # x in the polar cone -K*: ||x_t|| <= -x_n / mu
    x = np.array([-3.0, 0.5, 0.5])
    assert np.array_equal(project_cone(x, 0.5), np.zeros(3))


def test_in_between_lands_on_boundary():
    x = np.array([1.0, 3.0, 0.0])
    mu = 0.5
    p = project_cone(x, mu)
    # closed form: a = (mu ||x_t|| + x_n) / (1 + mu^2)
    a = (mu * 3.0 + 1.0) / (1 + mu ** 2)
    assert p == pytest.approx([a, mu * a, 0.0], rel=1e-14)
    assert np.hypot(p[1], p[2]) == pytest.approx(mu * p[0], rel=1e-14)


def test_frictionless_cone_is_the_half_line():
    assert np.array_equal(project_cone(np.array([-1.0, 2.0, 3.0]), 0.0), np.zeros(3))
    assert np.array_equal(project_cone(np.array([1.5, 2.0, 3.0]), 0.0), np.array([1.5, 0.0, 0.0]))


@given(vec, mus)
def test_projection_in_cone_and_idempotent(x, mu):
    p = project_cone(x, mu)
    assert in_cone(p, mu, tol=1e-12 * (1 + np.abs(x).max()))[0]
    assert np.allclose(project_cone(p, mu), p, rtol=1e-12, atol=1e-12 * (1 + np.abs(x).max()))


@given(vec, vec, mus)
def test_projection_non_expansive(x, y, mu):
    d = np.linalg.norm(project_cone(x, mu) - project_cone(y, mu))
    assert d <= np.linalg.norm(x - y) * (1 + 1e-12) + 1e-12


@given(vec, st.floats(0.01, 5.0))
def test_moreau_decomposition(x, mu):
    """x = P_K(x) - P_{K*}(-x), the two parts orthogonal (K* = K_{1/mu})."""
    p = project_cone(x, mu)
    d = project_cone(-x, 1.0 / mu)
    scale = 1 + np.abs(x).max()
    assert np.allclose(x, p - d, atol=1e-10 * scale)
    assert abs(p @ d) <= 1e-9 * scale ** 2


def test_modified_velocity():
    u = np.array([[0.1, 3.0, 4.0], [-1.0, 0.0, 0.0]])
    uh = modified_velocity(u, [0.5, 0.2])
    assert uh[0] == pytest.approx([0.1 + 0.5 * 5.0, 3.0, 4.0])
    assert uh[1] == pytest.approx([-1.0, 0.0, 0.0])
