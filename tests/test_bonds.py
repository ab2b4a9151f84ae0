"""Bonds of breakable grains (lcpgrain.dynamics.bonds) in the engine."""
import numpy as np
import pytest

from lcpgrain.dynamics.bonds import BondError, build_bonds
from lcpgrain.dynamics.model import Wall, initial_state
from lcpgrain.dynamics.simulation import Simulation
from lcpgrain.geometry.grains import random_grain
from lcpgrain.scenes.build import grain_model, rest_on_largest_face


def test_bond_table_of_a_star_grain():
    g = random_grain(1, d=0.04)
    model, info = grain_model([g], True, dt=1e-4)
    B = model.bonds
    assert info.n_tetra == 12 and info.n_bonds == 18 and len(B) == 54
    # every point carries a third of its face; all faces of the grain are there
    assert np.allclose(np.bincount(B.face, weights=B.area), B.face_area)
    assert B.face_area.sum() == pytest.approx(g.bonds.total_area, rel=1e-14)
    # mass of the tetrahedra together = mass of the hull (the unbreakable body)
    assert model.mass.sum() == pytest.approx(g.hull.mass, rel=1e-13)


def test_unbreakable_grain_is_one_body_with_the_same_mass_and_inertia():
    g = random_grain(2, d=0.03)
    brk, _ = grain_model([g], True, dt=1e-4)
    one, info = grain_model([g], False, dt=1e-4)
    assert one.n == 1 and one.bonds is None and info.n_bonds == 0
    # inertia of the tetrahedra about the common centroid (parallel axes) = the body's
    c = (brk.mass[:, None] * brk.shapes.centroid).sum(0) / brk.mass.sum()
    I = np.zeros((3, 3))
    for m, Ib, R, x in zip(brk.mass, brk.inertia, brk.shapes.rotation, brk.shapes.centroid):
        d = x - c
        I += R @ Ib @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    I1 = one.shapes.rotation[0] @ one.inertia[0] @ one.shapes.rotation[0].T
    assert np.allclose(I, I1, rtol=1e-12, atol=1e-12 * np.abs(I1).max())
    assert np.allclose(one.shapes.centroid[0], c, atol=1e-15)


def test_fully_broken_grain_creates_the_internal_face_area():
    g = random_grain(3, d=0.04)
    model, _ = grain_model([g], True, dt=1e-4)
    st = initial_state(model)
    bs = st.bond_state
    assert model.bonds.dS(bs) == 0.0 and model.bonds.fragments(bs)[0] == 1
    bs.intact[:] = False
    assert model.bonds.dS(bs) == pytest.approx(g.bonds.total_area, rel=1e-14)
    assert model.bonds.fragments(bs)[0] == 12
    # a face with one intact point still holds its two tetrahedra together
    bs.intact[model.bonds.face == 0] = [True, False, False]
    assert model.bonds.fragments(bs)[0] == 11


def test_intact_grain_in_free_flight_moves_as_one_rigid_body():
    g = random_grain(4, d=0.04)
    model, _ = grain_model([g], True, dt=1e-4, gravity=(0, 0, -9.81))
    rng = np.random.default_rng(0)
    v0 = rng.normal(size=3) * 0.2
    w0 = rng.normal(size=3) * 3.0
    c = (model.mass[:, None] * model.shapes.centroid).sum(0) / model.mass.sum()
    v = v0 + np.cross(w0, model.shapes.centroid - c)  # a rigid velocity field
    sim = Simulation(model, initial_state(model, v=v, w=np.tile(w0, (model.n, 1))))
    sim.run(200)
    assert sim.state.bond_state.intact.all()
    # distances between tetrahedra centroids unchanged, up to the scheme's own error:
    # positions advance along straight lines within a step, a rotation of the
    # assembly departs from that by (h w)^2 d per step, which the bonds' drift
    # correction takes back at the next step: (h w)^2 = 1e-7 here
    X0, X = model.shapes.centroid, sim.state.x
    D0 = np.linalg.norm(X0[:, None] - X0[None], axis=2)
    D = np.linalg.norm(X[:, None] - X[None], axis=2)
    hw = 1e-4 * np.linalg.norm(w0)
    assert np.abs(D - D0).max() <= 10 * hw ** 2 * g.d


@pytest.mark.parametrize("size", [1e-3, 4e-2, 1e-1])
def test_intact_grain_resting_on_a_plate_keeps_every_bond(size):
    """Bonds and positions hold at every size (the LMGC90 run lost 0-16 % at step 1)."""
    g = rest_on_largest_face(random_grain(3, d=size))
    model, _ = grain_model([g], True, walls=[Wall((0, 0, 0), (0, 0, 1))], dt=1e-4, C_n=1e6, tol=1e-8)
    sim = Simulation(model)
    sim.run(1000)
    bs = sim.state.bond_state
    assert bs.intact.all() and bs.lost == 0
    assert np.abs(sim.state.x - model.shapes.centroid).max() <= 1e-6 * size


@pytest.mark.parametrize("size", [1e-3, 4e-2, 1e-1])
def test_resting_grain_every_step_converges(size):
    # borderline at 10 cm: with the scipy assembly two of the 1000 steps ended at
    # 1.006e-8 and 1.03e-8 (> tol); round-off of the numba assembly tips them under
    g = rest_on_largest_face(random_grain(3, d=size))
    model, _ = grain_model([g], True, walls=[Wall((0, 0, 0), (0, 0, 1))], dt=1e-4, C_n=1e6, tol=1e-8)
    sim = Simulation(model)
    sim.run(1000)
    assert sim.steps_not_converged == 0


def test_broken_bond_never_comes_back():
    g = rest_on_largest_face(random_grain(3, d=0.04))
    model, _ = grain_model([g], True, walls=[Wall((0, 0, 0), (0, 0, 1))], dt=1e-4)
    sim = Simulation(model)
    sim.state.bond_state.intact[:3] = False  # break face points by hand
    sim.run(20)
    assert not sim.state.bond_state.intact[:3].any()
    bonded, c, _ = model.bonds.match(sim.last.contacts, sim.state)
    idx = model.bonds._lookup(sim.last.contacts.key)
    assert not bonded[np.isin(idx, [0, 1, 2])].any()


def test_bad_bonds_raise():
    g = random_grain(1, d=0.04)
    with pytest.raises(BondError, match="C_n"):
        grain_model([g], True, C_n=-1.0)
    model, _ = grain_model([g], False)
    with pytest.raises(BondError, match="area"):
        build_bonds(model.shapes, model.shapes.centroid, model.shapes.rotation, [[0, 0]], np.zeros((1, 3, 3)), [0.0],
                    [0], C_n=1e6, dt=1e-4, alert=1e-3)


# ---------------------------------------------------------------- detection of bonded grains
def test_bond_faces_are_generated_from_the_table():
    g = random_grain(1, d=0.04)
    model, _ = grain_model([g], True, dt=1e-4)
    B = model.bonds
    assert np.all(B.face_ref >= 0) and np.all(B.face_inc >= 0)
    # the reference face is on body_a, the incident face on body_b, and they are anti-parallel
    s = model.shapes
    body = np.searchsorted(s.face_start, np.c_[B.face_ref, B.face_inc], side="right") - 1
    np.testing.assert_array_equal(np.sort(body, axis=1), np.sort(B.face_bodies, axis=1))
    nr = np.einsum("kij,kj->ki", s.rotation[body[:, 0]], s.face_normals[B.face_ref])
    ni = np.einsum("kij,kj->ki", s.rotation[body[:, 1]], s.face_normals[B.face_inc])
    np.testing.assert_allclose(np.einsum("ki,ki->k", nr, ni), -1.0, atol=1e-12)


def test_detection_plan_follows_the_broken_points():
    gs = [random_grain(1, d=0.04), random_grain(2, d=0.04).transformed(translation=(0.05, 0, 0))]
    model, _ = grain_model(gs, True, dt=1e-4)
    B = model.bonds
    st = initial_state(model)
    bs = st.bond_state
    plan = B.detection_plan(bs)
    assert plan.n_fragments == 2 and len(plan.face_contacts) == B.n_faces and len(plan.include_pairs) == 0
    np.testing.assert_array_equal(plan.label, np.repeat([0, 1], 12))
    assert B.detection_plan(bs) is plan  # cached
    # break face 0 entirely and one point of face 1, in place
    bs.intact[B.face == 0] = False
    bs.intact[np.flatnonzero(B.face == 1)[0]] = False
    plan2 = B.detection_plan(bs)
    assert plan2 is not plan
    assert len(plan2.face_contacts) == B.n_faces - 2
    np.testing.assert_array_equal(plan2.include_pairs, np.sort(B.face_bodies[[1]], axis=1))
    refs = set(plan2.face_contacts[:, 0].tolist())
    assert B.face_ref[0] not in refs and B.face_ref[1] not in refs
    # every other face is there, ordered by its pair of bodies
    body = np.searchsorted(model.shapes.face_start, plan2.face_contacts, side="right") - 1
    key = body.min(1) * model.n + body.max(1)
    assert np.all(np.diff(key) > 0)
    assert B.fragments(bs)[0] == 2
    with pytest.raises(ValueError):
        plan2.label[0] = 5  # shared, read-only
    from lcpgrain.dynamics.model import ModelError
    from lcpgrain.dynamics.step import detect_step

    with pytest.raises(ModelError, match="detection"):
        detect_step(model, st, "some")


def _plate_scene():
    """Three bonded grains on a floor, a plate driven down at 0.5 m/s through a spring: resting, then breaking.

    (A kinematic rigid plate on rigid grains is an infeasible constraint: its reactions
    grow without bound and the run blows up, whichever detection path.)
    """
    gs = [rest_on_largest_face(random_grain(k, d=0.02)) for k in (3, 4, 5)]
    gs = [gr.transformed(translation=(0.025 * i, 0, 0)) for i, gr in enumerate(gs)]
    top = max(gr.hull.vertices[:, 2].max() for gr in gs)
    walls = [Wall((0, 0, 0), (0, 0, 1), name="floor"),
             Wall((0, 0, top + 1e-4), (0, 0, -1), mode="force", velocity=(0, 0, -0.5), mass=0.05,
                  stiffness=1e6, damping=2 * np.sqrt(1e6 * 0.05), name="plate")]
    return grain_model(gs, True, walls=walls, dt=1e-5, C_n=1e5, tol=1e-8)


def test_bonds_detection_gives_the_same_steps_as_detecting_every_pair():
    """Old path (every pair detected, same-fragment contacts dropped) against the new one, step by step."""
    from lcpgrain.dynamics.step import step

    model, _ = _plate_scene()
    sa = sb = initial_state(model)
    resting = broke = 0
    for k in range(70):
        na, ra = step(model, sa, detection="all")
        nb, rb = step(model, sb, detection="bonds")
        assert rb.n_detected < ra.n_detected
        np.testing.assert_array_equal(rb.contacts.key, ra.contacts.key)
        for name in ("point", "normal", "gap"):
            np.testing.assert_array_equal(getattr(rb.contacts, name), getattr(ra.contacts, name))
        np.testing.assert_array_equal(rb.r, ra.r)
        np.testing.assert_array_equal(nb.x, na.x)
        np.testing.assert_array_equal(nb.v, na.v)
        np.testing.assert_array_equal(nb.bond_state.intact, na.bond_state.intact)
        assert nb.bond_state.lost == na.bond_state.lost
        on_plate = np.any(ra.contacts.body_b == model.n + 1)
        resting += not on_plate
        broke = int((~nb.bond_state.intact).sum())
        sa, sb = na, nb
    assert resting >= 10 and broke >= 20  # both regimes were run
    assert model.bonds.fragments(sb.bond_state)[0] > 3


def test_an_intact_face_is_not_lost_when_its_features_change():
    """A drift that makes the narrow phase re-label a face's points loses them on the old path only."""
    from lcpgrain.dynamics.step import detect_step

    g = random_grain(4, d=0.04)
    model, _ = grain_model([g], True, dt=1e-4)
    B = model.bonds
    st = initial_state(model)
    f = 0
    a, b = sorted(B.face_bodies[f].tolist())
    nrm = st.R[a] @ model.shapes.face_normals[B.face_ref[f]]
    t = np.cross(nrm, [1.0, 0.0, 0.0])
    st.x[b] += 1e-3 * g.d * t / np.linalg.norm(t)  # 100 x the clipping slop, in the face's plane
    old = detect_step(model, st, "all")
    new = detect_step(model, st, "bonds")
    kept_old = B.match(old, st)[0]
    kept_new = B.match(new, st)[0]
    # the new path finds every bond point (the moved body's other faces too) ...
    assert kept_new.sum() == len(B) and np.isin(B.keys, new.key[kept_new]).all()
    # ... the old one loses some of face f's, and finds all those of the faces away from body b
    assert not np.isin(B.keys[B.face == f], old.key[kept_old]).all()
    away = ~np.isin(B.face, np.flatnonzero((B.face_bodies == b).any(1)))
    assert away.any() and np.isin(B.keys[away], old.key[kept_old]).all()
