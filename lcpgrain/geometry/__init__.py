"""Geometry of convex grains: polyhedra, mass properties, tetrahedral splits, bonds.

Stage 1 of the pipeline (geometry -> dynamics.detection -> ...). Everything here is
plain numpy/scipy, deterministic per seed, in SI units (metres, kilograms).
"""


class GeometryError(ValueError):
    """Invalid or degenerate geometric input (flat point set, too few points, ...).

    The message names the offending value.
    """


from lcpgrain.geometry.polyhedron import (  # noqa: E402  (GeometryError first)
    DEFAULT_DENSITY,
    ConvexPolyhedron,
    mass_properties,
    tetrahedra_mass_properties,
)
from lcpgrain.geometry.grains import (  # noqa: E402
    Bonds,
    Grain,
    SplitQuality,
    dihedral_angles,
    grain_from_points,
    random_grain,
    random_hull_points,
)
from lcpgrain.geometry.mesh import MeshError, MeshWarning, grain_from_mesh  # noqa: E402

__all__ = [
    "GeometryError",
    "DEFAULT_DENSITY",
    "ConvexPolyhedron",
    "mass_properties",
    "tetrahedra_mass_properties",
    "Bonds",
    "Grain",
    "SplitQuality",
    "dihedral_angles",
    "grain_from_points",
    "random_grain",
    "random_hull_points",
    "MeshError",
    "MeshWarning",
    "grain_from_mesh",
]
