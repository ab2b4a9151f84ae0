"""Bad input on the command line (``lcpgrain solve`` and ``lcpgrain example``).

Every case: exit code 1 (the CLI's "bad input"; 2 is "not converged"), exactly one line on
stderr naming what is wrong, nothing on stdout (so ``--json`` consumers see no half
object), no file written. Usage errors (unparseable values, unknown options, a missing
argument) follow the same convention. tests/test_cli.py has the missing / non-HDF5 file and
the unknown method; these are the others.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from lcpgrain.cli import main
from lcpgrain.generate import random_local_problem
from lcpgrain.io.fclib import write_problem

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def files(tmp_path):
    """A good problem file and damaged copies, in tmp_path/in; outputs go to tmp_path/out."""
    src = tmp_path / "in"
    src.mkdir()
    (tmp_path / "out").mkdir()
    good = write_problem(src / "good.hdf5", random_local_problem(m=4, seed=2))
    data = good.read_bytes()
    (src / "truncated.hdf5").write_bytes(data[: len(data) // 2])
    for name, edit in (("nan_q.hdf5", lambda f: f["fclib_local/vectors/q"].__setitem__(2, np.nan)),
                       ("negative_mu.hdf5", lambda f: f["fclib_local/vectors/mu"].__setitem__(1, -0.5))):
        (src / name).write_bytes(data)
        with h5py.File(src / name, "r+") as f:
            edit(f)
    (src / "folder.hdf5").mkdir()
    return tmp_path


def _run(argv):
    """main(argv) -> (code, stdout, stderr); argparse's usage errors end in SystemExit."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_size if p.is_file() else None) for p in sorted(root.rglob("*"))}


SOLVE_CASES = {
    "negative tolerance": (["{good}", "--tol", "-1"], "tol must be a positive finite number, got -1.0"),
    "NaN tolerance": (["{good}", "--tol", "nan"], "tol must be a positive finite number, got nan"),
    "infinite tolerance": (["{good}", "--tol", "inf"], "tol must be a positive finite number, got inf"),
    "tolerance not a number": (["{good}", "--tol", "tight"], "argument --tol: invalid float value: 'tight'"),
    "zero iteration cap": (["{good}", "--max-iter", "0"], "max_iter must be a positive integer, got 0"),
    "fractional iteration cap": (["{good}", "--max-iter", "2.5"], "argument --max-iter: invalid int value: '2.5'"),
    "negative time limit": (["{good}", "--time-limit", "-3"], "time_limit must be a positive number of seconds"),
    "zero time limit": (["{good}", "--time-limit", "0"], "time_limit must be a positive number of seconds, got 0.0"),
    "unknown option": (["{good}", "--fast"], "unrecognized arguments: --fast"),
    "no problem file": ([], "the following arguments are required: problem"),
    "truncated problem file": (["{in}/truncated.hdf5"], "truncated.hdf5"),
    "NaN in q": (["{in}/nan_q.hdf5"], "field /fclib_local/vectors/q: has a non-finite value nan at index 2"),
    "negative friction in the file": (["{in}/negative_mu.hdf5"],
                                      "field /fclib_local/vectors/mu: friction coefficient is negative (-0.5)"),
    "a folder as the problem": (["{in}/folder.hdf5"], "is a directory, not an FCLIB file"),
    "output into a missing folder": (["{good}", "--out", "{root}/nowhere/sol.hdf5"], "does not exist"),
    "output onto a folder": (["{good}", "--out", "{in}/folder.hdf5"], "--out {in}/folder.hdf5: is a directory"),
    "unknown method with an output file": (["{good}", "--method", "fastest", "--out", "{root}/out/sol.hdf5"],
                                           "unknown method 'fastest'"),
    "bad input with --json": (["{in}/nan_q.hdf5", "--json", "--out", "{root}/out/sol.hdf5"], "non-finite value"),
}


@pytest.mark.parametrize("case", list(SOLVE_CASES))
def test_solve_bad_input(files, case):
    args, match = SOLVE_CASES[case]
    fill = {"good": str(files / "in" / "good.hdf5"), "in": str(files / "in"), "root": str(files)}
    argv = ["solve"] + [a.format(**fill) for a in args]
    before = _snapshot(files)
    code, out, err = _run(argv)
    assert code == 1, (code, out, err)
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert match.format(**fill) in err, err
    assert err.startswith("lcpgrain")
    assert _snapshot(files) == before                       # nothing written, nothing changed


EXAMPLE_CASES = {
    "unknown example": (["sandpile"], "unknown example 'sandpile'; known: rest, incline, drop, tower, plate"),
    "negative step count": (["rest", "--steps", "-5"], "parameter 'steps' of example 'rest' must be > 0, got -5"),
    "fractional step count": (["rest", "--steps", "2.5"], "parameter 'steps' of example 'rest' must be an integer"),
    "NaN angle": (["incline", "--angle", "nan"], "parameter 'angle' of example 'incline' must be a finite number"),
    "time step not a number": (["drop", "--dt", "small"], "parameter 'dt' of example 'drop' must be a finite number"),
    "infinite time step": (["rest", "--dt", "inf"], "parameter 'dt' of example 'rest' must be a finite number, got inf"),
    "unknown parameter": (["incline", "--slope", "30"], "unknown parameter(s) ['slope'] for example 'incline'"),
    "parameter without a value": (["rest", "--steps"], "parameters must be given as --name VALUE pairs"),
    "value without a name": (["rest", "30"], "parameters must be given as --name VALUE pairs, got '30'"),
    "negative friction": (["incline", "--mu", "-0.3"], "model field 'mu' must be >= 0, got -0.3"),
    "zero solver tolerance": (["rest", "--tol", "0"], "model field 'tol' must be > 0 and finite, got 0"),
    "negative seed": (["plate", "--seed", "-1"], "parameter --seed must be an integer >= 0, got -1"),
    "progress as a parameter": (["rest", "--progress", "1"], "parameter --progress is not accepted"),
    "negative cube size": (["tower", "--L", "-0.02"], "parameter 'L' of example 'tower' must be > 0, got -0.02"),
}


@pytest.mark.parametrize("case", list(EXAMPLE_CASES))
def test_example_bad_input(tmp_path, monkeypatch, case):
    monkeypatch.chdir(tmp_path)
    args, match = EXAMPLE_CASES[case]
    code, out, err = _run(["example", *args, "--json"])
    assert code == 1, (code, out, err)
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert match in err, err
    assert os.listdir(tmp_path) == []


def test_unknown_command():
    code, out, err = _run(["oedometre"])
    assert code == 1 and out == "" and len(err.strip().splitlines()) == 1
    assert "invalid choice: 'oedometre'" in err


@pytest.mark.parametrize("argv, match", [
    (["solve", "{dir}/p.hdf5", "--tol", "-1", "--json"], "tol must be a positive finite number"),
    pytest.param(["example", "incline", "--mu", "-1", "--json"], "model field 'mu' must be >= 0",
                 marks=pytest.mark.slow),
    pytest.param(["solve", "--bogus"], "error:", marks=pytest.mark.slow),
])
def test_console_exit_code_and_one_line(tmp_path, argv, match):
    """Through a real process: exit 1, one line on stderr, no traceback."""
    from lcpgrain.generate import random_local_problem

    write_problem(tmp_path / "p.hdf5", random_local_problem(m=2, seed=0))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               NUMBA_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "lcpgrain.cli", *[a.format(dir=tmp_path) for a in argv]],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res
    assert res.stdout == "" and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert match in res.stderr and "Traceback" not in res.stderr
