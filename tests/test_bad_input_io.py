"""Bad FCLIB input: every case raises FclibError naming the file and the field, writes nothing."""
from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.sparse as sp

from lcpgrain.io.fclib import FclibError, read_guesses, read_problem, read_solution, write_problem
from lcpgrain.problem import ContactProblem, GlobalContactProblem, ProblemError


# ------------------------------------------------------------------ fixtures and helpers


def _local() -> ContactProblem:
    rng = np.random.default_rng(1)
    A = rng.standard_normal((6, 6))
    return ContactProblem(sp.csr_matrix(A @ A.T), rng.standard_normal(6), [0.3, 0.5], cohesion=[0.0, 1.0],
                          info={"title": "local"})


def _global() -> GlobalContactProblem:
    rng = np.random.default_rng(2)
    M = sp.diags([1.0, 2.0, 3.0, 4.0]).tocsr()
    H = sp.csr_matrix(rng.standard_normal((4, 6)))
    return GlobalContactProblem(M, H, rng.standard_normal(4), rng.standard_normal(6), [0.1, 0.2],
                                cohesion=[1.0, 0.0])


@pytest.fixture
def local_file(tmp_path) -> Path:
    path = tmp_path / "local.hdf5"
    write_problem(path, _local(), solution={"r": np.zeros(6)}, guesses=[{"r": np.zeros(6)}])
    return path


@pytest.fixture
def global_file(tmp_path) -> Path:
    path = tmp_path / "global.hdf5"
    write_problem(path, _global(), storage="triplet", solution={"r": np.zeros(6)})
    return path


def replace(path: Path, name: str, value) -> None:
    """Overwrite one dataset of a file (delete it when value is None)."""
    with h5py.File(path, "r+") as f:
        if name in f:
            del f[name]
        if value is not None:
            f[name] = value


def listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


def expect_error(path: Path, field: str | None, *, reader=read_problem, match: str | None = None,
                 **kw) -> FclibError:
    """The reader fails with FclibError naming file and field; the folder is unchanged."""
    before = listing(path.parent) if path.parent.exists() else None
    with pytest.raises(FclibError) as ei:
        reader(path, **kw)
    err = ei.value
    msg = str(err)
    assert isinstance(err, ProblemError) and isinstance(err, ValueError)
    assert msg.startswith(str(path)), msg
    assert err.source == str(path)
    if field is not None:
        assert f"field {field}:" in msg, msg
        assert err.field == field
    if match is not None:
        assert match in msg, msg
    after = listing(path.parent) if path.parent.exists() else None
    assert after == before, "reading must not create or remove files"
    return err


def expect_write_error(tmp_path: Path, problem, *, field: str | None, match: str | None = None,
                       target: str = "out.hdf5", **kw) -> FclibError:
    """write_problem fails, names file and field, leaves the folder exactly as it was."""
    path = tmp_path / target
    before = {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(FclibError) as ei:
        write_problem(path, problem, **kw)
    msg = str(ei.value)
    assert msg.startswith(str(path)), msg
    if field is not None:
        assert f"field {field}:" in msg, msg
    if match is not None:
        assert match in msg, msg
    after = {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before, "a failed write must leave no file and change none"
    return ei.value


# ------------------------------------------------------------------ the file itself


def test_missing_file(tmp_path):
    path = tmp_path / "nothing.hdf5"
    expect_error(path, None, match="file not found")
    assert not path.exists()


def test_missing_file_for_solution_and_guesses(tmp_path):
    path = tmp_path / "nothing.hdf5"
    expect_error(path, None, reader=read_solution, match="file not found")
    expect_error(path, None, reader=read_guesses, match="file not found")
    assert not path.exists()


def test_directory_instead_of_file(tmp_path):
    (tmp_path / "d.hdf5").mkdir()
    expect_error(tmp_path / "d.hdf5", None, match="directory")


def test_text_file(tmp_path):
    path = tmp_path / "text.hdf5"
    path.write_text("m n nz\n3 3 -2\n")
    expect_error(path, None, match="not an HDF5 file")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.hdf5"
    path.write_bytes(b"")
    expect_error(path, None, match="not an HDF5 file")


def test_truncated_file(local_file):
    data = local_file.read_bytes()
    local_file.write_bytes(data[: len(data) // 2])
    expect_error(local_file, None, match="truncated")


def test_no_fclib_group(tmp_path):
    path = tmp_path / "other.hdf5"
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)
    err = expect_error(path, "/fclib_local or /fclib_global", match="not an FCLIB file")
    assert "data" in str(err)


def test_both_groups_and_no_form(global_file, tmp_path):
    with h5py.File(global_file, "r+") as f:
        f.create_group("fclib_local")
    expect_error(global_file, None, match="pass form='local' or 'global'")


def test_asked_form_absent(local_file):
    expect_error(local_file, "/fclib_global", form="global", match="missing")


# ------------------------------------------------------------------ spacedim


def test_spacedim_not_3_local(local_file):
    replace(local_file, "fclib_local/spacedim", np.array([2], np.int32))
    expect_error(local_file, "/fclib_local/spacedim", match="is 2")


def test_spacedim_not_3_global(global_file):
    replace(global_file, "fclib_global/spacedim", np.array([2], np.int32))
    expect_error(global_file, "/fclib_global/spacedim", match="is 2")


def test_spacedim_missing(local_file):
    replace(local_file, "fclib_local/spacedim", None)
    expect_error(local_file, "/fclib_local/spacedim", match="missing")


def test_spacedim_not_one_value(local_file):
    replace(local_file, "fclib_local/spacedim", np.array([3, 3], np.int32))
    expect_error(local_file, "/fclib_local/spacedim", match="one integer")


# ------------------------------------------------------------------ sizes that disagree


def test_q_length_vs_W(local_file):
    replace(local_file, "fclib_local/vectors/q", np.zeros(5))
    expect_error(local_file, "/fclib_local/vectors/q", match="W is 6 x 6")


def test_W_not_square(local_file):
    replace(local_file, "fclib_local/W/n", np.array([9], np.int32))
    expect_error(local_file, "/fclib_local/W/n", match="square")


def test_W_rows_not_multiple_of_3(tmp_path):
    path = tmp_path / "w4.hdf5"
    write_problem(path, ContactProblem(sp.eye(6), np.zeros(6), [0.3, 0.5]))
    with h5py.File(path, "r+") as f:       # a valid 4 x 4 CSR (identity): rows 4 and 5 dropped
        f["fclib_local/W/m"][0] = 4
        f["fclib_local/W/n"][0] = 4
        p = f["fclib_local/W/p"][()]
        del f["fclib_local/W/p"]
        f["fclib_local/W/p"] = p[:5]
    expect_error(path, "/fclib_local/W/m", match="multiple of spacedim 3")


def test_mu_length_vs_contacts_local(local_file):
    replace(local_file, "fclib_local/vectors/mu", np.full(3, 0.3))
    expect_error(local_file, "/fclib_local/vectors/mu", match="2 contacts")


def test_mu_length_vs_contacts_global(global_file):
    replace(global_file, "fclib_global/vectors/mu", np.full(1, 0.3))
    expect_error(global_file, "/fclib_global/vectors/mu", match="2 contacts")


def test_cohesion_length_vs_contacts(local_file):
    replace(local_file, "fclib_local/vectors/cohesion", np.zeros(3))
    expect_error(local_file, "/fclib_local/vectors/cohesion", match="has 3 entries")


def test_ids_length_vs_contacts(local_file):
    replace(local_file, "fclib_local/vectors/ids", np.arange(3))
    expect_error(local_file, "/fclib_local/vectors/ids", match="has 3 entries")


def test_f_length_vs_M(global_file):
    replace(global_file, "fclib_global/vectors/f", np.zeros(5))
    err = expect_error(global_file, "/fclib_global/vectors/f", match="/fclib_global/M is 4 x 4")
    assert "5 entries" in str(err)


def test_M_not_square(global_file):
    replace(global_file, "fclib_global/M/n", np.array([5], np.int32))
    expect_error(global_file, "/fclib_global/M/n", match="square")


def test_H_rows_vs_M_and_f(global_file):
    replace(global_file, "fclib_global/H/m", np.array([5], np.int32))
    err = expect_error(global_file, "/fclib_global/H/m", match="H has 5 rows")
    assert "/fclib_global/vectors/f" in str(err)


def test_H_columns_not_multiple_of_3(global_file):
    replace(global_file, "fclib_global/H/n", np.array([7], np.int32))
    expect_error(global_file, "/fclib_global/H/n", match="multiple of spacedim 3")


def test_w_length_vs_H(global_file):
    replace(global_file, "fclib_global/vectors/w", np.zeros(9))
    expect_error(global_file, "/fclib_global/vectors/w", match="H is 4 x 6")


def test_negative_matrix_size(local_file):
    replace(local_file, "fclib_local/W/m", np.array([-6], np.int32))
    expect_error(local_file, "/fclib_local/W/m", match="negative")


# ------------------------------------------------------------------ matrix indices and storage


def test_triplet_row_index_out_of_range(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/M/i"][2] = 4
    expect_error(global_file, "/fclib_global/M/i", match="row index 4 at position 2 out of range [0, 4)")


def test_triplet_column_index_out_of_range(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/H/p"][0] = 6
    expect_error(global_file, "/fclib_global/H/p", match="column index 6")


def test_triplet_negative_index(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/H/i"][1] = -1
    expect_error(global_file, "/fclib_global/H/i", match="row index -1")


def test_csr_column_index_out_of_range(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/i"][3] = 6
    expect_error(local_file, "/fclib_local/W/i", match="column index 6")


def test_csc_row_index_out_of_range(tmp_path):
    path = tmp_path / "csc.hdf5"
    write_problem(path, _local(), storage="csc")
    with h5py.File(path, "r+") as f:
        f["fclib_local/W/i"][0] = 100
    expect_error(path, "/fclib_local/W/i", match="row index 100")


def test_csr_pointer_decreasing(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/p"][2] = 0
    expect_error(local_file, "/fclib_local/W/p", match="decreases")


def test_csr_pointer_wrong_length(local_file):
    p = h5py.File(local_file, "r")["fclib_local/W/p"][()]
    replace(local_file, "fclib_local/W/p", p[:-1])
    expect_error(local_file, "/fclib_local/W/p", match="expected 7 (m + 1 for CSR")


def test_csr_pointer_not_starting_at_zero(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/p"][0] = 1
    expect_error(local_file, "/fclib_local/W/p", match="starts at 1")


def test_csr_pointer_beyond_the_entries(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/p"][-1] += 5
    expect_error(local_file, "/fclib_local/W/i", match="fewer than p[-1]")


def test_triplet_arrays_shorter_than_nz(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/H/nz"][0] += 1
        f["fclib_global/H/nzmax"][0] += 1
    expect_error(global_file, "/fclib_global/H/i", match="fewer than nz")


def test_unknown_storage(local_file):
    replace(local_file, "fclib_local/W/nz", np.array([-3], np.int32))
    expect_error(local_file, "/fclib_local/W/nz", match="unknown storage")


def test_nzmax_smaller_than_entries(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/nzmax"][0] = 3
    expect_error(local_file, "/fclib_local/W/nzmax", match="less than")


# ------------------------------------------------------------------ missing fields, wrong kinds


def test_missing_matrix_values(local_file):
    replace(local_file, "fclib_local/W/x", None)
    expect_error(local_file, "/fclib_local/W/x", match="missing")


def test_missing_matrix_group(global_file):
    with h5py.File(global_file, "r+") as f:
        del f["fclib_global/H"]
    expect_error(global_file, "/fclib_global/H", match="missing")


def test_missing_vector(global_file):
    replace(global_file, "fclib_global/vectors/w", None)
    expect_error(global_file, "/fclib_global/vectors/w", match="missing")


def test_group_where_a_dataset_belongs(local_file):
    replace(local_file, "fclib_local/vectors/q", None)
    with h5py.File(local_file, "r+") as f:
        f.create_group("fclib_local/vectors/q")
    expect_error(local_file, "/fclib_local/vectors/q", match="is a group")


def test_strings_instead_of_numbers(local_file):
    replace(local_file, "fclib_local/vectors/q", np.array([b"0.1"] * 6))
    expect_error(local_file, "/fclib_local/vectors/q", match="holds strings, expected numbers")


def test_string_instead_of_integer(local_file):
    replace(local_file, "fclib_local/W/nz", "-2")
    expect_error(local_file, "/fclib_local/W/nz", match="holds strings, expected integers")


def test_fractional_index(global_file):
    i = h5py.File(global_file, "r")["fclib_global/M/i"][()].astype(float)
    i[1] += 0.5
    replace(global_file, "fclib_global/M/i", i)
    expect_error(global_file, "/fclib_global/M/i", match="non-integer value 1.5")


def test_matrix_not_a_vector(local_file):
    replace(local_file, "fclib_local/vectors/q", np.zeros((2, 3)))
    expect_error(local_file, "/fclib_local/vectors/q", match="must be a vector")


# ------------------------------------------------------------------ non-finite values


def test_nan_in_q(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/vectors/q"][4] = np.nan
    expect_error(local_file, "/fclib_local/vectors/q", match="non-finite value nan at index 4")


def test_inf_in_W(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/W/x"][0] = np.inf
    expect_error(local_file, "/fclib_local/W/x", match="non-finite value inf at index 0")


def test_nan_in_M(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/M/x"][1] = np.nan
    expect_error(global_file, "/fclib_global/M/x", match="non-finite")


def test_inf_in_f(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/vectors/f"][0] = -np.inf
    expect_error(global_file, "/fclib_global/vectors/f", match="non-finite value -inf")


def test_nan_in_mu(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/vectors/mu"][1] = np.nan
    expect_error(global_file, "/fclib_global/vectors/mu", match="non-finite")


def test_duplicates_summing_to_inf(global_file):
    with h5py.File(global_file, "r+") as f:    # two finite triplets at (0, 0) whose sum overflows
        M = f["fclib_global/M"]
        for k, v in (("i", [0, 0, 1, 2, 3]), ("p", [0, 0, 1, 2, 3]), ("x", [1.7e308, 1.7e308, 2.0, 3.0, 4.0])):
            del M[k]
            M[k] = np.array(v, dtype=float if k == "x" else np.int32)
        M["nz"][0] = M["nzmax"][0] = 5
    expect_error(global_file, "/fclib_global/M/x", match="non-finite")


# ------------------------------------------------------------------ signs


def test_negative_mu(local_file):
    with h5py.File(local_file, "r+") as f:
        f["fclib_local/vectors/mu"][1] = -0.2
    expect_error(local_file, "/fclib_local/vectors/mu", match="negative (-0.2) at contact 1")


def test_negative_cohesion(global_file):
    with h5py.File(global_file, "r+") as f:
        f["fclib_global/vectors/cohesion"][0] = -1.0
    expect_error(global_file, "/fclib_global/vectors/cohesion", match="negative (-1.0) at contact 0")


def test_nonpositive_mass_is_the_problem_error_with_the_file(global_file):
    with h5py.File(global_file, "r+") as f:
        x = f["fclib_global/M/x"]
        x[0] = 0.0
    err = expect_error(global_file, "/fclib_global/M", match="has a non-positive diagonal entry 0.0 at dof 0")
    assert isinstance(err.__cause__, ProblemError)


# ------------------------------------------------------------------ solutions and guesses


def test_solution_r_wrong_length(local_file):
    replace(local_file, "solution/r", np.zeros(5))
    expect_error(local_file, "/solution/r", reader=read_solution, match="has 5 entries, expected 6")


def test_solution_missing_r(local_file):
    replace(local_file, "solution/r", None)
    expect_error(local_file, "/solution/r", reader=read_solution, match="missing")


def test_solution_nan(global_file):
    with h5py.File(global_file, "r+") as f:
        f["solution/v"][0] = np.nan
    expect_error(global_file, "/solution/v", reader=read_solution, match="non-finite")


def test_solution_v_wrong_length(global_file):
    replace(global_file, "solution/v", np.zeros(3))
    expect_error(global_file, "/solution/v", reader=read_solution, match="expected 4")


def test_guess_missing(local_file):
    with h5py.File(local_file, "r+") as f:
        f["guesses/number_of_guesses"][0] = 2
    expect_error(local_file, "/guesses/2", reader=read_guesses, match="missing")


def test_guess_strings(local_file):
    replace(local_file, "guesses/1/u", np.array([b"x"] * 6))
    expect_error(local_file, "/guesses/1/u", reader=read_guesses, match="holds strings")


# ------------------------------------------------------------------ writing bad input


def test_write_not_a_problem(tmp_path):
    expect_write_error(tmp_path, {"W": np.eye(3)}, field=None, match="ContactProblem or GlobalContactProblem")


def test_write_unknown_storage(tmp_path):
    expect_write_error(tmp_path, _local(), field=None, match="storage must be one of", storage="coo")


def test_write_solution_wrong_length(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution/r", match="has 5 entries, expected 6",
                       solution={"r": np.zeros(5)})


def test_write_solution_nan(tmp_path):
    u = np.zeros(6)
    u[2] = np.nan
    expect_write_error(tmp_path, _global(), field="/solution/u", match="non-finite",
                       solution={"r": np.zeros(6), "u": u})


def test_write_solution_strings(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution/r", match="not numeric",
                       solution={"r": ["a"] * 6})


def test_write_solution_without_r(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution/r", match="missing", solution={"u": np.zeros(6)})


def test_write_local_solution_with_v(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution/v", match="no v",
                       solution={"r": np.zeros(6), "v": np.zeros(4)})


def test_write_guess_wrong_length(tmp_path):
    expect_write_error(tmp_path, _global(), field="/guesses/2/v", match="expected 4",
                       guesses=[{"r": np.zeros(6)}, {"r": np.zeros(6), "v": np.zeros(5)}])


def test_write_guesses_not_a_list(tmp_path):
    expect_write_error(tmp_path, _local(), field="/guesses", match="list of dicts", guesses={"r": np.zeros(6)})


def test_write_attribute_not_a_scalar(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution@history", match="must be a scalar",
                       solution={"r": np.zeros(6)}, attrs={"history": [1e-3, 1e-6]})


def test_write_attrs_without_solution(tmp_path):
    expect_write_error(tmp_path, _local(), field="/solution", match="without a solution", attrs={"error": 1.0})


def test_write_info_value_not_scalar(tmp_path):
    P = ContactProblem(_local().W, _local().q, [0.3, 0.5], info={"title": "t", "shape": (2, 3)})
    expect_write_error(tmp_path, P, field="/fclib_local/info@shape", match="must be a scalar")


def test_write_info_key_with_slash(tmp_path):
    P = ContactProblem(_local().W, _local().q, [0.3, 0.5], info={"a/b": "t"})
    expect_write_error(tmp_path, P, field="/fclib_local/info", match="without '/'")


def test_write_missing_folder(tmp_path):
    path = tmp_path / "no" / "such" / "folder.hdf5"
    with pytest.raises(FclibError, match="does not exist") as ei:
        write_problem(path, _local())
    assert str(ei.value).startswith(str(path))
    assert not (tmp_path / "no").exists()


def test_write_onto_a_directory(tmp_path):
    (tmp_path / "d.hdf5").mkdir()
    expect_write_error(tmp_path, _local(), field=None, match="is a directory", target="d.hdf5")


def test_write_error_leaves_existing_target_untouched(tmp_path):
    target = tmp_path / "out.hdf5"
    write_problem(target, _global())
    expect_write_error(tmp_path, _local(), field="/solution/u", match="expected 6",
                       solution={"r": np.zeros(6), "u": np.zeros(7)})
    assert isinstance(read_problem(target), GlobalContactProblem)
