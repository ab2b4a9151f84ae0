"""Grains from a user's mesh file: reading, checks, the hull's added volume, exact mass properties, the CLI."""
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from lcpgrain.cli import main  # noqa: E402
from lcpgrain.geometry import ConvexPolyhedron, GeometryError, MeshError, MeshWarning, grain_from_mesh  # noqa: E402
from lcpgrain.geometry.grains import random_hull_points  # noqa: E402
from lcpgrain.geometry.polyhedron import mass_properties  # noqa: E402

FORMATS = ("stl", "obj", "ply")


def prism(poly, h, center):
    """Watertight prism of height h over a polygon star-shaped about ``center`` (caps fanned from it)."""
    poly = np.asarray(poly, dtype=float)
    n = len(poly)
    v = np.vstack([np.column_stack([poly, np.zeros(n)]), np.column_stack([poly, np.full(n, h)]),
                   [[center[0], center[1], 0.0], [center[0], center[1], h]]])
    cb, ct = 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[cb, j, i], [ct, n + i, n + j], [i, j, n + j], [i, n + j, n + i]]  # counter-clockwise polygon
    return trimesh.Trimesh(v, np.array(f), process=False)


def write(mesh, path):
    mesh.export(path)
    return path


def star_polygon(k=5, R=1.0, r=0.5):
    ang = np.pi / 2 + np.arange(2 * k) * np.pi / k
    rad = np.where(np.arange(2 * k) % 2 == 0, R, r)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


@pytest.mark.parametrize("ext", FORMATS)
def test_cube_file_gives_the_cube_without_warning(tmp_path, ext):
    # sides exact in float32 (binary STL's precision), in centimetres
    path = write(trimesh.creation.box((2.0, 3.0, 4.0)), tmp_path / f"box.{ext}")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        g = grain_from_mesh(path, split="star", scale=0.01)
    assert g.volume == pytest.approx(0.02 * 0.03 * 0.04, rel=1e-12)
    assert g.d == pytest.approx(np.sqrt(0.02 ** 2 + 0.03 ** 2 + 0.04 ** 2), rel=1e-12)
    assert g.hull.n_faces == 6 and g.n_tets == 2 * 8 - 4
    assert g.tet_volume.sum() == pytest.approx(g.volume, rel=1e-12)


def test_scale_and_size(tmp_path):
    path = write(trimesh.creation.box((20.0, 30.0, 40.0)), tmp_path / "mm.stl")  # millimetres
    g = grain_from_mesh(path, split="star", scale=1e-3)
    assert g.volume == pytest.approx(24e-6, rel=1e-12)
    g2 = grain_from_mesh(path, split="star", size=0.01)
    assert g2.d == pytest.approx(0.01, rel=1e-12)
    assert g2.volume == pytest.approx(24e-6 * (0.01 / g.d) ** 3, rel=1e-12)
    with pytest.raises(MeshError, match="mm.stl.*not both"):
        grain_from_mesh(path, scale=1e-3, size=0.01)
    with pytest.raises(MeshError, match="scale must be"):
        grain_from_mesh(path, scale=-1.0)


def test_default_surface_split_is_breakable(tmp_path):
    path = write(trimesh.convex.convex_hull(random_hull_points(3, 10, d=0.04)), tmp_path / "rock.ply")
    g = grain_from_mesh(path, subgrain_size=0.01, seed=1)
    assert g.split == "surface" and g.n_tets > 2 * 10 - 4 and len(g.bonds) > 0
    assert g.tet_volume.sum() == pytest.approx(g.volume, rel=1e-12)
    again = grain_from_mesh(path, subgrain_size=0.01, seed=1)
    np.testing.assert_array_equal(again.points, g.points)   # deterministic per seed


@pytest.mark.parametrize("ext", FORMATS)
def test_l_shape_warns_with_the_added_volume(tmp_path, ext):
    L = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]
    path = write(prism(L, 1.0, (0.5, 0.5)), tmp_path / f"L.{ext}")
    s = 0.01
    with pytest.warns(MeshWarning, match=r"L\.%s.*not convex" % ext) as rec:
        g = grain_from_mesh(path, split="star", scale=s)
    w = rec[0].message
    # the L covers 3 unit squares; its hull cuts the reflex corner: 3.5
    assert w.mesh_volume == pytest.approx(3.0 * s ** 3, rel=1e-12)
    assert w.added_volume == pytest.approx(0.5 * s ** 3, rel=1e-9)
    assert w.added_percent == pytest.approx(100.0 / 6.0, rel=1e-9)
    assert g.volume == pytest.approx(3.5 * s ** 3, rel=1e-12)


def test_star_warns_with_the_added_volume():
    k, R, r = 5, 1.0, 0.5
    mesh = prism(star_polygon(k, R, r), 2.0, (0.0, 0.0))   # in memory: a file would round the coordinates
    star = k * R * r * np.sin(np.pi / k) * 2.0          # 2k triangles (R, r, angle pi/k), height 2
    pentagon = 0.5 * k * R * R * np.sin(2 * np.pi / k) * 2.0
    with pytest.warns(MeshWarning) as rec:
        grain_from_mesh(mesh, split="star")
    w = rec[0].message
    assert w.mesh_volume == pytest.approx(star, rel=1e-12)
    assert w.added_volume == pytest.approx(pentagon - star, rel=1e-9)
    assert w.added_percent == pytest.approx(100 * (pentagon - star) / star, rel=1e-9)


def test_a_trimesh_object_is_accepted():
    g = grain_from_mesh(trimesh.creation.icosphere(subdivisions=1, radius=0.02), split="star")
    assert g.hull.n_vertices == 42


def test_open_mesh_is_an_error_naming_the_file(tmp_path):
    box = trimesh.creation.box((1, 1, 1))
    path = write(trimesh.Trimesh(box.vertices, box.faces[:-1], process=False), tmp_path / "open.stl")
    with pytest.raises(MeshError, match=r"open\.stl: the mesh is not watertight: 3 open edges") as ei:
        grain_from_mesh(path)
    assert isinstance(ei.value, ValueError) and isinstance(ei.value, GeometryError)
    assert ei.value.reason == "not watertight" and ei.value.path == str(path)


@pytest.mark.parametrize("ext", FORMATS)
def test_empty_file_is_an_error(tmp_path, ext):
    path = tmp_path / f"empty.{ext}"
    path.write_bytes(b"")
    with pytest.raises(MeshError, match=f"empty.{ext}: empty file") as ei:
        grain_from_mesh(path)
    assert ei.value.reason == "empty"


def test_flat_meshes_are_errors(tmp_path):
    square = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    path = write(square, tmp_path / "square.stl")
    with pytest.raises(MeshError, match=r"square\.stl: the mesh is flat: its 4 vertices lie on a plane"):
        grain_from_mesh(path)
    # closed but of zero thickness (both sides of a triangle): watertight, still flat
    sheet = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 1]], process=False)
    assert sheet.is_watertight
    with pytest.raises(MeshError, match="flat") as ei:
        grain_from_mesh(sheet)
    assert ei.value.reason == "flat"


def test_unreadable_and_unknown_files(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\ngarbage")
    with pytest.raises(MeshError, match=r"bad\.ply: cannot be read as PLY"):
        grain_from_mesh(bad)
    junk = tmp_path / "junk.stl"
    junk.write_text("hello world")
    with pytest.raises(MeshError, match=r"junk\.stl: the mesh is empty"):
        grain_from_mesh(junk)
    other = tmp_path / "rock.abc"
    other.write_text("1 2 3")
    with pytest.raises(MeshError, match=r"rock\.abc: unknown mesh format '\.abc'"):
        grain_from_mesh(other)
    with pytest.raises(MeshError, match="missing.stl: no such mesh file"):
        grain_from_mesh(tmp_path / "missing.stl")


def test_inconsistent_orientation_is_an_error():
    box = trimesh.creation.box((1, 1, 1))
    f = box.faces.copy()
    f[0] = f[0][::-1]
    with pytest.raises(MeshError, match="not consistently oriented") as ei:
        grain_from_mesh(trimesh.Trimesh(box.vertices, f, process=False))
    assert ei.value.reason == "orientation"


def test_inverted_mesh_has_the_same_grain():
    m = trimesh.creation.box((0.01, 0.02, 0.03))
    m.invert()  # inward normals: negative signed volume
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        g = grain_from_mesh(m, split="star")
    assert g.volume == pytest.approx(6e-6, rel=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_mass_properties_match_trimesh_on_random_hulls(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(int(rng.integers(5, 60)), 3)) * rng.uniform(0.005, 0.05, size=3) + rng.normal(size=3)
    hull = trimesh.convex.convex_hull(pts)
    mp = hull.mass_properties                      # density 1: inertia in m^5
    V, c, I = mass_properties(hull.vertices, hull.faces)
    scale = np.abs(mp.inertia).max()
    assert V == pytest.approx(mp.volume, rel=1e-12)
    np.testing.assert_allclose(c, mp.center_mass, rtol=1e-12, atol=1e-12 * np.abs(pts).max())
    np.testing.assert_allclose(I, mp.inertia, rtol=1e-12, atol=1e-12 * scale)
    # lcpgrain's own hull of the points (Qhull, faces merged) and of the mesh file's grain
    P = ConvexPolyhedron.from_points(pts, density=1.0)
    assert P.volume == pytest.approx(mp.volume, rel=1e-12)
    np.testing.assert_allclose(P.centroid, mp.center_mass, rtol=1e-12, atol=1e-12 * np.abs(pts).max())
    np.testing.assert_allclose(P.inertia, mp.inertia, rtol=1e-12, atol=1e-12 * scale)
    g = grain_from_mesh(hull, split="star", density=1.0)
    np.testing.assert_allclose(g.hull.inertia, mp.inertia, rtol=1e-12, atol=1e-12 * scale)


# ----------------------------------------------------------------------------- CLI

FAST = ["--split", "star", "--max-travel", "0.004", "--dt", "1e-4", "--json"]


def test_cli_mesh_prints_the_same_keys_as_crush(tmp_path, capsys):
    path = write(trimesh.convex.convex_hull(random_hull_points(1, 8, d=3.0)), tmp_path / "rock.stl")
    out = tmp_path / "m.h5"
    assert main(["crush", "--mesh", str(path), "--size", "0.01", "--out", str(out)] + FAST) == 0
    cap = capsys.readouterr()
    row = json.loads(cap.out)
    assert cap.err == ""                              # convex: no warning
    assert main(["crush", "--size", "0.01"] + FAST) == 0
    ref = json.loads(capsys.readouterr().out)
    assert set(row) == set(ref) and set(row["energy_at_failure"]) == set(ref["energy_at_failure"])
    assert row["d"] == pytest.approx(0.01, rel=1e-12) and row["n_tetra"] == 2 * 8 - 4 and row["steps"] > 0
    assert out.exists() and out.with_suffix(".png").exists()
    # --mesh-scale keeps the file's size: 3 file units x 0.004 (to binary STL's float32 precision)
    assert main(["crush", "--mesh", str(path), "--mesh-scale", "0.004"] + FAST) == 0
    assert json.loads(capsys.readouterr().out)["d"] == pytest.approx(0.012, rel=1e-6)


def test_cli_non_convex_mesh_warns_on_stderr(tmp_path, capsys):
    path = write(prism([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], 1.0, (0.5, 0.5)), tmp_path / "L.obj")
    assert main(["crush", "--mesh", str(path), "--size", "0.01"] + FAST) == 0
    cap = capsys.readouterr()
    json.loads(cap.out)
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "L.obj" in err[0] and "16.67 %" in err[0]


@pytest.mark.parametrize("make, match", [
    (lambda d: write(trimesh.Trimesh(trimesh.creation.box().vertices, trimesh.creation.box().faces[:-1],
                                     process=False), d / "open.stl"), "open.stl: the mesh is not watertight"),
    (lambda d: (d / "empty.ply").write_bytes(b"") * 0 or d / "empty.ply", "empty.ply: empty file"),
    (lambda d: d / "missing.obj", "missing.obj: no such mesh file"),
])
def test_cli_bad_mesh_one_line_exit_1(tmp_path, capsys, make, match):
    path = make(tmp_path)
    out = tmp_path / "r.h5"
    assert main(["crush", "--mesh", str(path), "--out", str(out)] + FAST) == 1
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert cap.out == "" and len(err) == 1 and match in err[0]
    assert not out.exists()


def test_cli_mesh_scale_with_size_is_a_usage_error(tmp_path, capsys):
    path = write(trimesh.creation.box((1, 1, 1)), tmp_path / "b.stl")
    assert main(["crush", "--mesh", str(path), "--mesh-scale", "0.01", "--size", "0.01", "--json"]) == 1
    assert "--mesh-scale and --size" in capsys.readouterr().err
    assert main(["crush", "--mesh-scale", "0.01", "--json"]) == 1
    assert "--mesh-scale needs --mesh" in capsys.readouterr().err


def test_missing_trimesh_names_the_extra(tmp_path):
    path = write(trimesh.creation.box((1, 1, 1)), tmp_path / "b.stl")
    code = ("import sys; sys.modules['trimesh'] = None\n"
            "from lcpgrain.geometry import grain_from_mesh\n"
            "try:\n    grain_from_mesh(sys.argv[1])\n"
            "except ImportError as e:\n    print(e)\n")
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "lcpgrain[mesh]" in res.stdout and "b.stl" in res.stdout
