"""A column of 3 breakable grains under a plate: the bonded engine scene of the condensation tests."""
from lcpgrain.dynamics.model import Wall
from lcpgrain.geometry.grains import random_grain
from lcpgrain.scenes.build import grain_model, rest_on_largest_face


def column_model(solver: str, tol: float):
    """3 breakable grains (12 tetrahedra, 54 bond points each) stacked on a floor, a plate pressed by 200 N."""
    grains, z = [], 0.0
    for k in range(3):
        g = rest_on_largest_face(random_grain(10 + k, d=0.04), z=z)
        z = float(g.hull.vertices[:, 2].max())
        grains.append(g)
    walls = [Wall((0, 0, 0), (0, 0, 1), name="floor"),
             Wall((0, 0, z), (0, 0, -1), mode="force", force=200.0, mass=0.5, name="plate")]
    model, _ = grain_model(grains, True, walls=walls, dt=1e-5, C_n=1e6, solver=solver, tol=tol)
    return model
