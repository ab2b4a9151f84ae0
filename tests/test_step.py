"""One Moreau-Jean step (lcpgrain.dynamics.step) of tiny scenes against hand computations.

With theta = 1/2, step h, gravity g: M (v+ - v-) = h f + H r, x+ = x- + h (v- + v+) / 2,
R+ = R- exp(h W x) (W = R^T w, body frame); a contact of gap g enters the problem when
g + h (1 - theta) u-_n <= 0 (Moreau's index set), and then u+_n = 0 while it pushes.
"""
import numpy as np
import pytest

from _tiny_scenes import L, RHO, cubes_model, floor, state
from lcpgrain.dynamics.model import Wall
from lcpgrain.dynamics.step import step

G = 9.81
H = 1e-4
M_CUBE = RHO * L ** 3


def _same_state(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("x", "R", "v", "w", "wall_point",
                                                                         "wall_velocity", "keys", "r_prev"))


@pytest.mark.parametrize("theta", [0.5, 1.0])
def test_free_flight_step(theta):
    """Far from the floor: v+ = v- + h g, x+ = x- + h ((1 - theta) v- + theta v+), a turn of h w about w."""
    model = cubes_model([(0, 0, 0.1)], [floor()], dt=H, theta=theta)
    v0, w0 = np.array([0.2, -0.1, 0.5]), np.array([0.0, 0.0, 30.0])
    s0 = state(model, v=[v0], w=[w0])
    before = s0.copy()
    s1, rep = step(model, s0)
    assert _same_state(s0, before)                                 # the input state is left alone
    assert rep.n_detected == 0 and rep.n_active == 0 and rep.solver is None and rep.r.shape == (0, 3)
    v1 = v0 + H * np.array([0, 0, -G])
    assert np.allclose(s1.v[0], v1, rtol=0, atol=1e-15)
    assert np.allclose(s1.x[0], s0.x[0] + H * ((1 - theta) * v0 + theta * v1), rtol=0, atol=1e-15)
    a = H * 30.0                                                   # a cube's inertia is isotropic: w stays
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    assert np.allclose(s1.R[0], Rz @ s0.R[0], rtol=0, atol=1e-15)
    assert np.allclose(s1.w[0], w0, rtol=0, atol=1e-12)
    assert s1.t == pytest.approx(H, rel=1e-15) and s1.step == 1 and s1.keys.size == 0


def test_cube_hitting_the_floor_stops_in_one_step():
    """At gap g < h |v_z| / 2 the contact enters; the impact is inelastic: v_z+ = 0, r_n = m (|v_z| + g h)."""
    vz, gap = -1.0, 2e-5
    model = cubes_model([(0, 0, gap)], [floor()], dt=H, mu=0.5, tol=1e-12, gyroscopic=False)
    s0 = state(model, v=[[0, 0, vz]])
    s1, rep = step(model, s0)
    assert rep.n_active == rep.n_detected and rep.n_active >= 3 and rep.solver["converged"]
    assert np.allclose(s1.v[0], 0.0, rtol=0, atol=1e-12) and np.allclose(s1.w[0], 0.0, rtol=0, atol=1e-9)
    Rn = M_CUBE * (-vz + G * H)
    assert rep.r[:, 0].sum() == pytest.approx(Rn, rel=1e-10, abs=0)
    assert np.allclose(rep.u[:, 0], 0.0, rtol=0, atol=1e-12)          # u+_n = 0 where it pushes
    # the floor takes r_n down and no net sideways impulse (the corners' tangential parts may cancel)
    assert rep.wall_impulse[0] == pytest.approx([0, 0, -Rn], rel=1e-10, abs=1e-12 * Rn)
    assert s1.x[0, 2] == pytest.approx(s0.x[0, 2] + H * vz / 2, rel=1e-12, abs=0)
    # the warm-start memory: the contacts' keys sorted, their reactions in that order
    assert np.array_equal(s1.keys, np.sort(rep.contacts.key))
    assert np.array_equal(s1.r_prev, rep.r[np.argsort(rep.contacts.key, kind="stable")])


def test_a_contact_that_will_not_close_stays_out():
    """Within the alert distance but g > h |v_z| / 2: detected, not in the problem, free flight."""
    vz, gap = -1.0, 8e-5
    model = cubes_model([(0, 0, gap)], [floor()], dt=H, alert=1e-3)
    s1, rep = step(model, state(model, v=[[0, 0, vz]]))
    assert rep.n_detected >= 3 and rep.n_active == 0 and rep.solver is None
    assert s1.v[0, 2] == pytest.approx(vz - G * H, rel=1e-15, abs=0)


def test_cube_sliding_on_the_floor_slows_by_mu_g_h():
    mu, v = 0.3, 0.5
    model = cubes_model([(0, 0, 0)], [floor()], dt=H, mu=mu, tol=1e-12, gyroscopic=False)
    s0 = state(model, v=[[v, 0, 0]])
    s1, rep = step(model, s0)
    assert s1.v[0] == pytest.approx([v - mu * G * H, 0, 0], rel=1e-9, abs=1e-12)
    Rn = M_CUBE * G * H
    assert rep.r[:, 0].sum() == pytest.approx(Rn, rel=1e-9, abs=0)
    # the impulse on the floor (F^T r): the cube's weight down, friction mu r_n forward, on the cone's boundary
    F = rep.contacts.frames()
    imp = np.einsum("kij,ki->j", F, rep.r)
    assert imp == pytest.approx([mu * Rn, 0, -Rn], rel=1e-9, abs=1e-12 * Rn)
    assert rep.wall_impulse[0] == pytest.approx(imp, rel=1e-13, abs=1e-15 * Rn)
    assert np.allclose(s1.w[0], 0.0, rtol=0, atol=1e-9)                 # the corners keep it from tipping
    assert s1.x[0, 0] == pytest.approx(s0.x[0, 0] + H * (v + v - mu * G * H) / 2, rel=1e-12, abs=0)


def test_walls_move_as_driven():
    """A velocity wall moves by h V; a force wall of mass M (no contact) gains h F / M along its normal."""
    V, F, Mw = np.array([0.0, 0.0, -0.2]), 3.0, 0.5
    walls = [floor(), Wall((0, 0, 0.05), (0, 0, -1), mode="velocity", velocity=tuple(V), name="top"),
             Wall((0.05, 0, 0), (-1, 0, 0), mode="force", force=F, mass=Mw, velocity=(-0.1, 0, 0), name="side")]
    model = cubes_model([(0, 0, 0.02)], walls, dt=H)
    s0 = state(model)
    s1, rep = step(model, s0)
    assert rep.n_active == 0
    assert s1.wall_point[1] == pytest.approx(s0.wall_point[1] + H * V, rel=1e-15, abs=1e-18)
    V0 = 0.1                                             # speed along the side wall's normal -x
    V1 = V0 + H * F / Mw
    assert s1.wall_velocity[2] == pytest.approx([-V1, 0, 0], rel=1e-14, abs=0)
    assert s1.wall_point[2] == pytest.approx(s0.wall_point[2] + [-H * (V0 + V1) / 2, 0, 0], rel=1e-14, abs=0)
    assert np.array_equal(s1.wall_point[0], s0.wall_point[0])


def test_the_overlap_correction_moves_positions_not_velocities():
    """A cube 1 mm into the floor: without the correction it stays there; with beta = 0.2 the
    overlap shrinks about 0.8 per step while the cube stays at rest and the ledger closes."""
    from lcpgrain.dynamics.model import ModelError
    from lcpgrain.dynamics.simulation import Simulation

    depth = 1e-3
    gaps = {}
    for beta in (0.0, 0.2):
        m = cubes_model([(0, 0, -depth)], [floor(0.3)], dt=1e-3, tol=1e-10, overlap_correction=beta)
        sim = Simulation(m, state(m), check_overlap=None)
        for _ in range(20):
            rep = sim.step()
        gaps[beta] = rep.contacts.gap.min()
        assert np.abs(sim.state.v).max() < 1e-9 and np.abs(sim.state.w).max() < 1e-9
        assert abs(sim.ledger.total.E_drift) < 1e-12
    assert gaps[0.0] == pytest.approx(-depth, rel=1e-6)
    # 19 corrections by the start of step 20: 1 mm x 0.8^19 = 14.4 um
    assert gaps[0.2] == pytest.approx(-depth * 0.8 ** 19, rel=1e-3)
    with pytest.raises(ModelError, match="overlap_correction"):
        cubes_model([(0, 0, 0)], [floor()], overlap_correction=1.5)


def test_the_overlap_correction_is_part_of_the_fingerprint(tmp_path):
    from lcpgrain.dynamics.checkpoint import CheckpointMismatch, model_fingerprint
    from lcpgrain.dynamics.simulation import Simulation

    m0 = cubes_model([(0, 0, 0)], [floor()], dt=1e-3)
    m1 = m0.replace(overlap_correction=0.2)
    assert model_fingerprint(m0)[0] != model_fingerprint(m1)[0]
    assert "overlap_correction" not in model_fingerprint(m0)[1]       # at its default: as before it existed
    sim = Simulation(m0, state(m0))
    sim.step()
    ck = sim.save_checkpoint(tmp_path / "ck.h5")
    with pytest.raises(CheckpointMismatch, match="overlap_correction"):
        Simulation.resume(ck, m1)
