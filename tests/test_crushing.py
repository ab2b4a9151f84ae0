"""The single-grain crushing scene: failure criterion, outputs (HDF5, VTK, figure) and the CLI contract."""
import json

import numpy as np
import pytest

from lcpgrain.cli import main
from lcpgrain.scenes.crushing import SCHEMA, crush, load_results, plot_force_displacement, save_results, write_vtk

CONTRACT = {"F_R", "sigma_R", "d", "n_tetra", "n_bonds", "bonds_broken", "dS", "E_rupt_ledger", "E_fric", "E_shock",
            "W_ext", "steps", "wall_s"}


@pytest.fixture(scope="module")
def small():
    return crush(size=0.01, seed=0, subgrain_size=0.005, frame_every=25)


def test_failure_is_where_the_criterion_first_holds(small):
    r = small
    assert r.failed and r.failure_mode in ("drop", "split")
    F = r.curve["force"]
    frac = r.curve["largest_fragment"]
    assert F.size == frac.size == r.steps
    i = int(np.flatnonzero(r.curve["displacement"] >= r.travel_at_failure)[0])
    # the first step where the criterion holds ...
    if r.failure_mode == "split":
        k = int(np.flatnonzero(frac < 0.8)[0])
    else:
        peak = np.maximum.accumulate(F)
        k = int(np.flatnonzero((F < 0.9 * peak) & (r.curve["broken_faces"] > 0))[0])
    assert k >= i
    # ... and F_R is the running peak there
    assert r.F_R == pytest.approx(F[:k + 1].max(), rel=1e-12)
    assert r.sigma_R == pytest.approx(r.F_R / r.d ** 2, rel=1e-12)
    assert np.all(frac[:k] >= 0.8 - 1e-12) or r.failure_mode == "drop"
    # the first bond broke at or before the failure, at a force no larger than F_R
    assert r.F_first_break <= r.F_R


def test_crack_area_is_the_sum_of_the_broken_faces(small):
    r = small
    g = r.grain
    assert 0 < r.bonds_broken <= r.n_bonds == len(g.bonds)
    assert 0 < r.dS <= g.bonds.area.sum() * (1 + 1e-12)
    assert r.fragments >= 2


def test_results_round_trip_and_vtk(small, tmp_path):
    path = save_results([small], tmp_path / "c.h5", params={"size": 0.01})
    rows = load_results(path)
    assert len(rows) == 1
    assert rows[0]["F_R"] == small.F_R and rows[0]["failure_mode"] == small.failure_mode
    np.testing.assert_array_equal(rows[0]["curve"]["force"], small.curve["force"])
    assert not list(tmp_path.glob(".*tmp*"))
    import h5py
    with h5py.File(path) as h:
        assert h.attrs["schema"] == SCHEMA
        assert h["run_0/frames/x"].shape[1:] == (small.n_tetra, 3)
    pvd = write_vtk(small, tmp_path / "vtk")
    import meshio
    frames = sorted((tmp_path / "vtk").glob("frame_*.vtu"))
    assert len(frames) == len(small.frames["step"]) and pvd.exists()
    mesh = meshio.read(frames[-1])
    assert mesh.cells[0].data.shape == (small.n_tetra, 4)
    assert len(np.unique(mesh.cell_data["fragment"][0])) == small.fragments
    # the tetrahedra of the last frame keep their volume (rigid bodies)
    P = mesh.points[mesh.cells[0].data]
    vol = np.abs(np.einsum("ij,ij->i", P[:, 1] - P[:, 0], np.cross(P[:, 2] - P[:, 0], P[:, 3] - P[:, 0]))) / 6
    np.testing.assert_allclose(vol, small.grain.tet_volume, rtol=1e-9)
    png = plot_force_displacement([small], tmp_path / "f.png")
    assert png.stat().st_size > 1000


def test_load_rejects_another_file(tmp_path):
    import h5py
    p = tmp_path / "x.h5"
    with h5py.File(p, "w") as h:
        h.attrs["schema"] = "something else"
    with pytest.raises(ValueError, match="not a crushing results file"):
        load_results(p)


@pytest.mark.parametrize("kw, match", [({"size": -0.01}, "size"), ({"dt": 1e-2}, "too large"),
                                       ({"friction": float("nan")}, "friction"), ({"split_fraction": 1.5}, "split")])
def test_bad_parameters_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        crush(**kw)


def test_cli_contract(tmp_path, capsys):
    out = tmp_path / "r.h5"
    assert main(["crush", "--size", "0.01", "--tetra-size", "0.005", "--seed", "1", "--json", "--out", str(out)]) == 0
    row = json.loads(capsys.readouterr().out)
    assert CONTRACT <= set(row)
    from lcpgrain.geometry.grains import random_grain
    assert row["d"] == pytest.approx(0.01)
    assert row["n_tetra"] == random_grain(1, d=0.01, split="surface", subgrain_size=0.005).n_tets > 12
    assert out.exists() and out.with_suffix(".png").exists()


def test_cli_bad_value_one_line_exit_1(tmp_path, capsys):
    assert main(["crush", "--size", "-1", "--json"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--size" in err[0]

