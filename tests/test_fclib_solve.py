"""Every shared FCLIB problem read and solved to 1e-8 (Siconos 4.4 error) by lcpgrain."""
import warnings

import pytest

import lcpgrain
from conftest import fclib_files
from lcpgrain.io.fclib import read_problem

FILES = fclib_files()


@pytest.mark.skipif(not FILES, reason="shared FCLIB data (../shared/data/fclib) not found: fresh clone")
@pytest.mark.parametrize("path", FILES, ids=[f.name for f in FILES])
def test_shared_problem_solved_to_1e8(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # upper-triangle M warnings are tested in test_fclib
        p = read_problem(path)
    res = lcpgrain.solve(p, method="auto", tol=1e-8)
    assert res.converged, f"{path.name}: {res.message} ({res.info.get('phases')})"
    assert res.error <= 1e-8
