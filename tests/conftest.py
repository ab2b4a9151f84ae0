"""Shared test configuration: a deterministic hypothesis profile, the FCLIB data folder."""
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("lcpgrain", derandomize=True, deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow], print_blob=True)
settings.load_profile("lcpgrain")

#: the FCLIB replay corpus kept with the tests (Siconos' Apache-2.0 test problems, see its README)
FCLIB_DIR = Path(__file__).resolve().parent / "data" / "fclib"


def child_env() -> dict:
    """The environment of a child process: this checkout first on its path, numba and OpenMP on one thread."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    env["NUMBA_NUM_THREADS"] = "1"
    env["OMP_NUM_THREADS"] = "1"
    return env


def fclib_files():
    """The corpus' FCLIB files (a missing corpus is an error of the checkout, not a skip)."""
    files = sorted(FCLIB_DIR.glob("*.hdf5"))
    assert files, f"the FCLIB corpus {FCLIB_DIR} is empty or missing"
    return files


@pytest.fixture
def fclib_dir():
    assert FCLIB_DIR.is_dir(), f"the FCLIB corpus {FCLIB_DIR} is missing"
    return FCLIB_DIR
