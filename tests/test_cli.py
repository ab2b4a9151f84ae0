"""The ``lcpgrain`` command line: output, exit codes, one-line errors."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from lcpgrain.cli import main
from lcpgrain.generate import granular_problem, random_local_problem
from lcpgrain.io.fclib import read_problem, write_problem


@pytest.fixture
def problem_file(tmp_path):
    path = tmp_path / "step.hdf5"
    write_problem(path, granular_problem(n_bodies=40, seed=7))
    return path


def test_solve_json_prints_one_object(problem_file, capsys):
    code = main(["solve", str(problem_file), "--method", "nsgs", "--tol", "1e-9", "--json"])
    out = capsys.readouterr().out
    data = json.loads(out)  # nothing else on stdout
    assert code == 0
    for key in ("r", "u"):
        assert key not in data
    assert data["converged"] is True and data["error"] <= 1e-9 and data["contacts"] > 0
    assert {"error", "error_q", "iterations", "converged", "status", "message", "wall_s"} <= set(data)


def test_solve_out_writes_problem_and_solution(problem_file, tmp_path, capsys):
    out = tmp_path / "solved.hdf5"
    assert main(["solve", str(problem_file), "--method", "nsgs", "--out", str(out)]) == 0
    assert "contacts" in capsys.readouterr().out
    with h5py.File(out) as h:
        sol = h["solution"]
        assert {"method", "error", "error_q", "iterations", "wall_s"} <= set(sol.attrs)
        r = sol["r"][()]
        assert sol.attrs["error"] <= 1e-8
    p = read_problem(out)
    from lcpgrain.residual import fc3d_error
    assert fc3d_error(p.to_local(), r)[0] <= 1e-8


def test_not_converged_exits_2_and_says_so(tmp_path, capsys):
    path = tmp_path / "p.hdf5"
    write_problem(path, granular_problem(n_bodies=200, seed=1))
    code = main(["solve", str(path), "--method", "nsgs", "--max-iter", "1", "--tol", "1e-14"])
    assert code == 2
    assert "not converged" in capsys.readouterr().out


@pytest.mark.parametrize("make, match", [
    (lambda d: d / "missing.hdf5", "missing.hdf5"),
    (lambda d: (d / "text.hdf5").write_text("not hdf5") and d / "text.hdf5", "text.hdf5"),
])
def test_bad_file_one_line_exit_1(tmp_path, capsys, make, match):
    path = make(tmp_path)
    code = main(["solve", str(path)])
    err = capsys.readouterr().err
    assert code == 1
    assert len(err.strip().splitlines()) == 1 and match in err


def test_unknown_method_exit_1(problem_file, capsys):
    assert main(["solve", str(problem_file), "--method", "magic"]) == 1
    err = capsys.readouterr().err
    assert "unknown method 'magic'" in err and len(err.strip().splitlines()) == 1


def test_bad_input_writes_nothing(tmp_path):
    out = tmp_path / "out.hdf5"
    main(["solve", str(tmp_path / "missing.hdf5"), "--out", str(out)])
    assert not out.exists() and not list(tmp_path.iterdir())


def test_console_script_runs():
    res = subprocess.run([sys.executable, "-m", "lcpgrain.cli", "methods"], capture_output=True, text=True)
    assert res.returncode == 0 and "nsgs" in res.stdout.split()
