"""Grains from a user's mesh file (STL, OBJ, PLY, ...): its convex hull, split into tetrahedra.

Scanned rock shapes come as triangle meshes. :func:`grain_from_mesh` reads one
through trimesh (the optional extra ``mesh``: ``pip install 'lcpgrain[mesh]'``),
checks it (not empty, finite, not flat, watertight, consistently oriented), takes
the convex hull of its vertices and builds a breakable :class:`~lcpgrain.geometry.grains.Grain`
from it (:func:`~lcpgrain.geometry.grains.grain_from_points`). lcpgrain's grains
are convex: a mesh that is not gets a :class:`MeshWarning` with the volume the
hull adds (m^3 and % of the mesh's own volume, both exact:
:func:`~lcpgrain.geometry.polyhedron.mass_properties` of the mesh's triangles).

Units
-----
A mesh file has no units: its coordinates are multiplied by ``scale`` (the factor
from the file's units to metres, e.g. 1e-3 for a scan in millimetres; default 1,
a file in metres), or the hull is rescaled to a largest dimension (max
vertex-vertex distance) of ``size`` metres. Give one or the other: ``size`` sets
the grain's size whatever the file's units, ``scale`` keeps the scanned size.
Scaling is about the file's origin; the grain keeps the file's position and
orientation (the crushing scene rests it on its largest face).

Errors
------
:class:`MeshError` (a :class:`~lcpgrain.geometry.GeometryError`, so a ValueError)
names the file and what is wrong: not found, a format trimesh does not read, an
unreadable file, empty (no triangles), non-finite coordinates, flat (all vertices
on a plane, a line or a point), not watertight (open edges: the surface does not
enclose a volume), inconsistently oriented faces, bad ``scale`` / ``size``.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from lcpgrain.geometry import GeometryError
from lcpgrain.geometry.grains import Grain, grain_from_points
from lcpgrain.geometry.polyhedron import DEFAULT_DENSITY, ConvexPolyhedron, mass_properties

__all__ = ["MeshError", "MeshWarning", "grain_from_mesh", "FLAT_RTOL", "CONVEX_RTOL"]

#: A mesh whose vertices lie within FLAT_RTOL x its size of a plane is flat (no volume).
FLAT_RTOL = 1e-9
#: A hull adding less than CONVEX_RTOL x the hull's volume is taken as the mesh itself (convex: no warning).
CONVEX_RTOL = 1e-9


class MeshError(GeometryError):
    """A mesh that cannot become a grain; the message names the file and what is wrong.

    Attributes
    ----------
    path : str
        The file (or ``"<trimesh.Trimesh>"`` for a mesh object).
    reason : str
        One of "not found", "format", "unreadable", "empty", "non-finite", "flat",
        "not watertight", "orientation", "scale".
    """

    def __init__(self, message: str, path: str = "", reason: str = ""):
        super().__init__(message)
        self.path = path
        self.reason = reason

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.reason))


class MeshWarning(UserWarning):
    """The mesh is not convex: its convex hull, the grain, adds volume.

    Attributes
    ----------
    path : str
    added_volume : float, m^3
        Hull volume minus mesh volume (after scaling).
    added_percent : float
        ``added_volume`` in % of the mesh volume.
    mesh_volume, hull_volume : float, m^3
    """

    def __init__(self, message: str, path: str = "", added_volume: float = 0.0, added_percent: float = 0.0,
                 mesh_volume: float = 0.0, hull_volume: float = 0.0):
        super().__init__(message)
        self.path = path
        self.added_volume = added_volume
        self.added_percent = added_percent
        self.mesh_volume = mesh_volume
        self.hull_volume = hull_volume


def _trimesh(name: str):
    try:
        import trimesh
    except ImportError:
        raise ImportError(f"{name}: reading a mesh needs trimesh, in lcpgrain's optional extra 'mesh': "
                          "pip install 'lcpgrain[mesh]'", name="trimesh") from None
    return trimesh


def _load(source):
    """(vertices (n, 3) float64, faces (m, 3) int64, name) of a file or a trimesh.Trimesh."""
    if isinstance(source, (str, os.PathLike)):
        name = os.fspath(source)
        p = Path(name)
        if not p.exists():
            raise MeshError(f"{name}: no such mesh file", name, "not found")
        if p.is_dir():
            raise MeshError(f"{name}: is a directory, not a mesh file", name, "unreadable")
        trimesh = _trimesh(name)
        known = sorted(trimesh.exchange.load.mesh_formats(), key=len, reverse=True)
        ext = next((k for k in known if p.name.lower().endswith("." + k)), None)
        if ext is None:
            raise MeshError(f"{name}: unknown mesh format {p.suffix or '(no extension)'!r} (trimesh reads "
                            "stl, obj, ply, off, glb, ...)", name, "format")
        if p.stat().st_size == 0:
            raise MeshError(f"{name}: empty file (no triangles)", name, "empty")
        try:
            mesh = trimesh.load(name, force="mesh")
        except Exception as exc:  # trimesh's readers raise anything from ValueError to IndexError
            raise MeshError(f"{name}: cannot be read as {ext.upper()} ({type(exc).__name__}: {exc})", name,
                            "unreadable") from None
        if not hasattr(mesh, "faces"):  # a point cloud, or an empty scene
            raise MeshError(f"{name}: holds no triangle mesh (got {type(mesh).__name__})", name, "empty")
    else:
        trimesh = _trimesh("<trimesh.Trimesh>")
        if not isinstance(source, trimesh.Trimesh):
            raise MeshError(f"grain_from_mesh: expected a path or a trimesh.Trimesh, got {type(source).__name__}",
                            "", "unreadable")
        mesh = source
        name = str(getattr(mesh, "metadata", {}).get("file_name") or "<trimesh.Trimesh>")
    v = np.array(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    f = np.array(mesh.faces, dtype=np.int64).reshape(-1, 3)
    return v, f, name


def _check(v: np.ndarray, f: np.ndarray, name: str) -> None:
    """Empty, non-finite, flat, open or inconsistently oriented meshes raise MeshError."""
    if f.shape[0] == 0 or v.shape[0] == 0:
        raise MeshError(f"{name}: the mesh is empty (no triangles)", name, "empty")
    used = np.unique(f)
    if used[0] < 0 or used[-1] >= v.shape[0]:
        raise MeshError(f"{name}: a face refers to vertex {int(used[-1] if used[-1] >= v.shape[0] else used[0])}, "
                        f"the mesh has {v.shape[0]}", name, "unreadable")
    p = v[used]
    if not np.all(np.isfinite(p)):
        raise MeshError(f"{name}: non-finite vertex coordinates", name, "non-finite")
    size = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) if p.shape[0] >= 2 else np.zeros(1)
    # the smallest singular value over sqrt(n) is the RMS distance to the best plane
    thick = float(sv[2] / np.sqrt(p.shape[0])) if sv.size >= 3 else 0.0
    if not size > 0 or thick <= FLAT_RTOL * size:
        dim = int(np.sum(sv > FLAT_RTOL * max(size, 1e-300) * np.sqrt(p.shape[0])))
        what = ("a point", "a line", "a plane")[min(dim, 2)]
        raise MeshError(f"{name}: the mesh is flat: its {p.shape[0]} vertices lie on {what} (size {size:.6g} in "
                        "the file's units): no volume", name, "flat")
    # every edge in exactly two faces, in opposite directions (a closed, consistently oriented surface)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    und, count = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    if np.any(count != 2):
        n_open, n_multi = int(np.sum(count == 1)), int(np.sum(count > 2))
        parts = ([f"{n_open} open edges (in one face only)"] if n_open else []) + \
                ([f"{n_multi} edges in more than two faces"] if n_multi else [])
        raise MeshError(f"{name}: the mesh is not watertight: {' and '.join(parts)} of {und.shape[0]}; its "
                        "surface does not enclose a volume", name, "not watertight")
    directed = np.unique(e, axis=0)
    if directed.shape[0] != e.shape[0]:
        raise MeshError(f"{name}: faces are not consistently oriented ({e.shape[0] - directed.shape[0]} edges run "
                        "the same way in their two faces): the enclosed volume is undefined", name, "orientation")


def grain_from_mesh(mesh, split: str = "surface", subgrain_size: float | None = None, seed=0, *,
                    scale: float | None = None, size: float | None = None, density: float = DEFAULT_DENSITY,
                    min_dihedral_deg: float = 5.0, max_repairs: int = 50) -> Grain:
    """A breakable grain from a mesh file or a trimesh.Trimesh: its convex hull, split into tetrahedra.

    Parameters
    ----------
    mesh : str, os.PathLike or trimesh.Trimesh
        A mesh file in a format trimesh reads (STL, OBJ, PLY, OFF, GLB, ...), or a mesh.
    split : {"surface", "delaunay", "star"}
        Tetrahedral split (:func:`~lcpgrain.geometry.grains.random_grain`). Default
        "surface", the crushing test's.
    subgrain_size : float, m, optional
        Sub-grain size of the "delaunay" and "surface" splits; default half the
        grain's largest dimension (the crushing test's 2 cm sub-grains at 4 cm).
    seed : int
        Seed of the split's interior (and surface) points.
    scale : float, optional
        Factor from the file's units to metres (default 1: a file in metres).
    size : float, m, optional
        Rescale the hull to this largest dimension instead (not with ``scale``).
    density : float, kg/m^3
    min_dihedral_deg, max_repairs
        As in :func:`~lcpgrain.geometry.grains.random_grain`.

    Returns
    -------
    Grain
        Its ``hull`` is the convex hull of the (scaled) mesh vertices; ``seed`` None.

    Warns
    -----
    MeshWarning
        When the mesh is not convex: the volume its hull adds.

    Raises
    ------
    MeshError
        Naming the file: not found, unknown format, unreadable, empty, non-finite,
        flat, not watertight, inconsistently oriented, bad ``scale`` / ``size``.
    ImportError
        trimesh is not installed (the optional extra ``mesh``).
    GeometryError
        Bad split arguments.
    """
    v, f, name = _load(mesh)
    if scale is not None and size is not None:
        raise MeshError(f"{name}: give scale (file units to metres) or size (the grain's largest dimension, m), "
                        "not both", name, "scale")
    for label, val in (("scale", scale), ("size", size)):
        if val is not None and not (isinstance(val, (int, float, np.integer, np.floating))
                                    and not isinstance(val, bool) and np.isfinite(val) and val > 0):
            raise MeshError(f"{name}: {label} must be a finite number > 0, got {val!r}", name, "scale")
    _check(v, f, name)
    used = np.unique(f)
    pts = v[used]
    try:
        hull = ConvexPolyhedron.from_points(pts, density)
    except GeometryError as exc:
        raise MeshError(f"{name}: the mesh's convex hull is degenerate: {exc}", name, "flat") from None
    factor = float(scale) if scale is not None else (float(size) / hull.size if size is not None else 1.0)
    mesh_volume = abs(mass_properties(v * factor, f)[0])
    hull_points = np.asarray(hull.vertices) * factor
    if subgrain_size is None and split != "star":
        subgrain_size = 0.5 * hull.size * factor
    g = grain_from_points(hull_points, split=split, subgrain_size=subgrain_size, seed=seed, density=density,
                          min_dihedral_deg=min_dihedral_deg, max_repairs=max_repairs)
    added = g.hull.volume - mesh_volume
    if added > CONVEX_RTOL * g.hull.volume:
        pct = 100.0 * added / mesh_volume if mesh_volume > 0 else float("inf")
        warnings.warn(MeshWarning(f"{name}: the mesh is not convex: its convex hull (the grain) adds "
                                  f"{added:.6g} m^3, {pct:.4g} % of the mesh volume {mesh_volume:.6g} m^3",
                                  name, float(added), float(pct), float(mesh_volume), float(g.hull.volume)),
                      stacklevel=2)
    return g
