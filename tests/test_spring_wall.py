"""The stability limit of spring-driven walls (explicit spring and dashpot in the Moreau-Jean step)."""
import dataclasses

import numpy as np
import pytest

from lcpgrain.dynamics.model import ModelError, Wall, make_model, spring_step_limit
from lcpgrain.geometry.shapes import ShapeTable
from lcpgrain.geometry.polyhedron import ConvexPolyhedron


def _radius(h, k, m, c, theta=0.5):
    """Spectral radius of one step of m x'' = -k x - c x' (forces explicit, x by the theta rule)."""
    w2, g = k / m, c / m
    vrow = [1 - h * g, -h * w2]
    xrow = [h * ((1 - theta) + theta * (1 - h * g)), 1 - theta * h * h * w2]
    return max(abs(np.linalg.eigvals(np.array([vrow, xrow]))))


@pytest.mark.parametrize("zeta", [0.05, 0.25, 0.5, 1.0, 2.0])
def test_limit_is_where_the_step_turns_unstable(zeta):
    k, m = 1e6, 0.1
    c = 2 * zeta * np.sqrt(k * m)
    lim = spring_step_limit(k, m, c)
    assert _radius(0.99 * lim, k, m, c) <= 1 + 1e-9
    assert _radius(1.01 * lim, k, m, c) > 1 + 1e-6


def test_model_refuses_a_step_above_the_limit():
    shapes = ShapeTable.from_polyhedra([ConvexPolyhedron.tetrahedron(np.array(
        [[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], dtype=float))])
    k, m = 1e6, 0.1
    c = 2 * np.sqrt(k * m)
    lim = spring_step_limit(k, m, c)
    wall = Wall((0, 0, 0.02), (0, 0, -1), mode="force", mass=m, stiffness=k, damping=c, name="plate")
    make_model(shapes, walls=[wall], dt=0.9 * lim)
    with pytest.raises(ModelError, match="plate.*too large"):
        make_model(shapes, walls=[wall], dt=1.1 * lim)


def test_undamped_spring_is_refused():
    assert spring_step_limit(1e6, 0.1, 0.0) == 0.0
    assert _radius(1e-6, 1e6, 0.1, 0.0) > 1  # gains energy even at a tiny step
    shapes = ShapeTable.from_polyhedra([ConvexPolyhedron.tetrahedron(np.array(
        [[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], dtype=float))])
    with pytest.raises(ModelError, match="undamped"):
        make_model(shapes, walls=[Wall((0, 0, 0.02), (0, 0, -1), mode="force", mass=0.1, stiffness=1e6)], dt=1e-5)


# --------------------------------------------------------------------------- the implicit spring

def _plate_model(spring, dt, k=1e6, m=0.1, zeta=0.5, vd=-0.01, theta=0.5, cube_side=None, gravity=(0.0, 0.0, 0.0),
                 far=-1.0):
    """A force-driven plate on a spring whose far end moves at ``vd`` (m/s, along z); a tetrahedron ``far``
    m away along z, or a cube of side ``cube_side`` on a fixed floor under the plate."""
    from lcpgrain.dynamics.model import initial_state
    from lcpgrain.scenes.examples import cube

    c = 2 * zeta * np.sqrt(k * m)
    if cube_side is None:
        poly = ConvexPolyhedron.tetrahedron(np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]) + far)
        walls = [Wall((0, 0, 0.0), (0, 0, 1), mode="force", mass=m, stiffness=k, damping=c, velocity=(0, 0, vd),
                      spring=spring, name="plate")]
    else:
        poly = cube(cube_side)
        walls = [Wall((0, 0, 0), (0, 0, 1)),
                 Wall((0, 0, cube_side), (0, 0, -1), mode="force", mass=m, stiffness=k, damping=c,
                      velocity=(0, 0, -vd), spring=spring, name="plate")]
    model = make_model(ShapeTable.from_polyhedra([poly]), walls=walls, dt=dt, theta=theta, gravity=gravity,
                       tol=1e-10)
    return model, initial_state(model)


def _theta_rule(n, h, k, m, c, vd, theta):
    """Displacement and speed of m s'' = k (vd t - s) + c (vd - s') by the theta rule, written out."""
    mh = m + theta * h * c + theta * theta * h * h * k
    s, V, t, out = 0.0, 0.0, 0.0, []
    for _ in range(n):
        Sk = k * (vd * t - s) + c * (vd - V)
        Vp = (m * V + h * ((1 - theta) * Sk + theta * (k * (vd * (t + h) - s - h * (1 - theta) * V) + c * vd))) / mh
        s, V, t = s + h * ((1 - theta) * V + theta * Vp), Vp, t + h
        out.append((s, V))
    return np.array(out)


@pytest.mark.parametrize("theta, zeta", [(0.5, 0.5), (0.5, 0.0), (1.0, 0.2)])
def test_implicit_spring_follows_the_theta_rule_beyond_the_explicit_limit(theta, zeta):
    from lcpgrain.dynamics.step import step

    k, m, vd = 1e6, 0.1, -0.01
    h = 4 * np.sqrt(m / k)                         # 4x the explicit limit at critical damping
    with pytest.raises(ModelError, match="too large|undamped"):
        _plate_model("explicit", h, k=k, m=m, zeta=zeta, vd=vd, theta=theta)
    model, s = _plate_model("implicit", h, k=k, m=m, zeta=zeta, vd=vd, theta=theta)
    ref = _theta_rule(60, h, k, m, 2 * zeta * np.sqrt(k * m), vd, theta)
    got, drift, scale = [], 0.0, 0.0
    for _ in range(60):
        s, rep = step(model, s)
        got.append((s.wall_point[0][2], s.wall_velocity[0][2]))
        drift += abs(rep.energy.E_drift)
        scale += abs(rep.energy.W_ext) + abs(rep.energy.dK)
    got = np.array(got)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    assert drift <= 1e-12 * scale                  # the ledger books the force the plate felt
    # the plate follows the far end (no growth): bounded lag, and at theta = 1/2 undamped a steady oscillation
    assert np.abs(got[:, 0] - vd * h * np.arange(1, 61)).max() < 10 * abs(vd) * np.sqrt(m / k) + 1e-12


def _theta_rule_driven(speeds, h, k, m, c, theta):
    """As :func:`_theta_rule`, the far end at ``speeds[i]`` over step i (its position continuous)."""
    mh = m + theta * h * c + theta * theta * h * h * k
    s, V, X, out = 0.0, 0.0, 0.0, []
    for vd in speeds:
        Sk = k * (X - s) + c * (vd - V)
        Vp = (m * V + h * ((1 - theta) * Sk + theta * (k * (X + h * vd - s - h * (1 - theta) * V) + c * vd))) / mh
        s, V, X = s + h * ((1 - theta) * V + theta * Vp), Vp, X + h * vd
        out.append((s, V))
    return np.array(out)


@pytest.mark.parametrize("spring, factor", [("explicit", 0.5), ("implicit", 3.0)])
def test_a_new_drive_speed_moves_the_far_end_on_from_where_it_is(spring, factor):
    """Simulation.set_drive_speed mid-run: the plate follows the theta rule with a continuous far end."""
    from lcpgrain.dynamics.simulation import Simulation, SimulationError

    k, m, zeta = 1e6, 0.1, 1.0
    h = factor * np.sqrt(m / k)
    model, s0 = _plate_model(spring, h, k=k, m=m, zeta=zeta, vd=-0.01, far=1.0)   # the body 1 m above the plate
    sim = Simulation(model, s0, keep_history=False)
    speeds = [-0.01] * 20 + [-0.04] * 20 + [0.02] * 20   # along the plate's normal (+z)
    got = []
    for i, v in enumerate(speeds):
        if i in (20, 40):
            sim.set_drive_speed(0, v)
        sim.step()
        got.append((sim.state.wall_point[0][2], sim.state.wall_velocity[0][2]))
    c = 2 * zeta * np.sqrt(k * m)
    if spring == "implicit":
        np.testing.assert_allclose(np.array(got), _theta_rule_driven(speeds, h, k, m, c, 0.5), rtol=1e-9, atol=1e-15)
    # a jump of the far end would show as a spring force of k x jump: the lag stays that of a steady drive
    lag = np.array(got)[:, 0] - np.cumsum(np.array(speeds) * h)
    assert np.abs(lag).max() < 10 * 0.04 * np.sqrt(m / k)
    assert sim.state.wall_drive[0, 0] == 0.02
    assert abs(sim.ledger.total.E_drift) <= 1e-10 * (abs(sim.ledger.total.W_ext) + abs(sim.ledger.total.dK))
    with pytest.raises(SimulationError, match="not a force-driven wall"):
        sim.set_drive_speed(1, 0.0)
    with pytest.raises(ModelError, match="wall_drive.*finite"):
        sim.set_drive_speed(0, float("nan"))


def test_implicit_and_explicit_springs_agree_as_the_step_shrinks():
    from lcpgrain.dynamics.step import step

    k, m = 1e6, 0.1
    h = 0.05 * np.sqrt(m / k)
    end = {}
    for spring in ("explicit", "implicit"):
        model, s = _plate_model(spring, h, k=k, m=m, zeta=1.0)
        for _ in range(400):
            s, _ = step(model, s)
        end[spring] = s.wall_point[0][2]
    assert end["implicit"] == pytest.approx(end["explicit"], rel=2e-3)
    assert end["implicit"] != end["explicit"]      # two schemes, not one


@pytest.mark.parametrize("spring, factor", [("explicit", 0.5), ("implicit", 0.5), ("implicit", 5.0)])
def test_plate_lands_on_a_cube_and_carries_the_spring_force(spring, factor):
    """A plate 1 mm above a cube, pulled down by its spring: impact, then rest under load."""
    from lcpgrain.dynamics.step import step

    k, m, L, v = 1e5, 0.05, 0.02, 0.01
    h = factor * np.sqrt(m / k)                    # factor 5: 5x the explicit limit
    model, s = _plate_model(spring, h, k=k, m=m, zeta=1.0, vd=v, cube_side=L, gravity=(0, 0, -9.81))
    s.wall_point[1] = s.wall_point[1] + np.array([0.0, 0.0, 1e-3])
    model = model.replace(walls=(model.walls[0], dataclasses.replace(model.walls[1], point=tuple(s.wall_point[1]))))
    worst = 0.0
    for _ in range(int(round(1000 / factor))):
        s, rep = step(model, s)
        e = rep.energy
        scale = abs(e.W_ext) + abs(e.dK) + e.E_fric + e.E_shock
        worst = max(worst, abs(e.E_drift + e.W_gyro + e.W_stab) - 1e-6 * scale)
    assert worst <= 1e-12                           # J: the ledger closes on every step
    plate_force = rep.wall_impulse[1][2] / h        # N, along the plate's normal (-z) from the cube
    spring_force = k * (v * s.t - (L + 1e-3 - s.wall_point[1][2]))
    assert abs(plate_force) == pytest.approx(spring_force, rel=5e-3)
    assert spring_force > 100.0 and abs(s.wall_velocity[1][2]) < 1e-6 and np.isfinite(s.x).all()
