"""Shared test configuration: a deterministic hypothesis profile, the FCLIB data folder."""
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("lcpgrain", derandomize=True, deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow], print_blob=True)
settings.load_profile("lcpgrain")

#: ../shared/data/fclib beside the repository (absent on a user's fresh clone)
FCLIB_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fclib"


def fclib_files():
    """The shared FCLIB files, or an empty list."""
    return sorted(FCLIB_DIR.glob("*.hdf5")) if FCLIB_DIR.is_dir() else []


@pytest.fixture
def fclib_dir():
    if not FCLIB_DIR.is_dir():
        pytest.skip(f"shared FCLIB data not found at {FCLIB_DIR} (a fresh clone has no ../shared)")
    return FCLIB_DIR
