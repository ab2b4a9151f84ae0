"""A bonded pair of tetrahedra sheared under compression breaks at C_t A + mu N (C_t = mu C_n), holds below.

Rotations are locked (infinite inertia), so that each contact point sees the same
relative velocity: stopping the relative motion (2 V_t, 0, -2 V_n) of two equal
masses m takes the impulse N = m V_n (normal, compressive) and T = m V_t
(tangential); the bond face's three points can give at most
mu (N + C_n A h) of tangential impulse in total (the shifted cone, summed). The
split of T among the three points is not unique (9 unknowns, 3 dofs), so the
test is on the face: broken (all three points) exactly when T > mu (N + C_n A h).
"""
import dataclasses

import numpy as np
import pytest

from lcpgrain.dynamics.model import initial_state, make_model_from
from lcpgrain.dynamics.simulation import Simulation
from tests.test_bond_pull import pair


def locked_pair():
    model, area = pair()
    n = model.n
    model = make_model_from(dataclasses.replace(model, inertia=np.tile(np.eye(3) * 1e30, (n, 1, 1)),
                                                inv_inertia=np.zeros((n, 3, 3)), solver="nsgs", gyroscopic=False))
    return model, area


@pytest.mark.parametrize("factor, breaks", [(0.9, False), (0.99, False), (1.01, True), (1.1, True)])
def test_shear_breaks_at_tangential_cohesion_plus_friction(factor, breaks):
    model, area = locked_pair()
    C_n, h, mu = model.bonds.C_n, model.dt, model.mu
    m = model.mass[0]
    V_n = 0.2 * C_n * area * h / m          # compression: N = m V_n
    N = m * V_n
    T_star = mu * (N + C_n * area * h)      # (C_t A + mu N) h with C_t = mu C_n
    V_t = factor * T_star / m
    st = initial_state(model, v=[[-V_t, 0, V_n], [V_t, 0, -V_n]])
    sim = Simulation(model, st)
    rep = sim.step()
    assert rep.solver["converged"]
    face_broken = bool(model.bonds.broken_faces(sim.state.bond_state)[0])
    assert face_broken == breaks
    R = rep.r.sum(axis=0)                   # total impulse in the contact frame (n, t1, t2)
    assert R[0] == pytest.approx(N, rel=1e-8)
    if breaks:
        # the face gave all the tangential impulse it had, and the bodies still slide
        assert np.hypot(R[1], R[2]) == pytest.approx(T_star, rel=1e-8)
        assert abs(sim.state.v[1, 0] - sim.state.v[0, 0]) > 1e-3 * V_t
    else:
        assert np.hypot(R[1], R[2]) == pytest.approx(m * V_t, rel=1e-8)
        assert abs(sim.state.v[1, 0] - sim.state.v[0, 0]) <= 1e-8 * V_t
        assert sim.state.bond_state.intact.any()
