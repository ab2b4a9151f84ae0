"""Numba flags of the dynamics kernels, derived from the package-wide ones.

The package flags live in :mod:`lcpgrain._numba` (``cache=True, fastmath=False``);
the detection kernels add ``error_model="numpy"`` (no Python ZeroDivisionError
checks in the hot loops; every division in them is guarded explicitly) and
``nogil=True``. Every kernel in :mod:`lcpgrain.dynamics` is ``@njit(**NJIT)`` (or
``**NJIT_PARALLEL`` where it uses ``prange``), so they change here and nowhere else.
"""
from __future__ import annotations

from numba import njit, prange  # noqa: F401  (re-exported for the kernels)

from lcpgrain._numba import NJIT as _PACKAGE_NJIT

NJIT = {**_PACKAGE_NJIT, "error_model": "numpy", "nogil": True}
"""Flags of the serial kernels."""

NJIT_PARALLEL = {**NJIT, "parallel": True}
"""Flags of the kernels that use ``prange`` (fixed static partition: deterministic output)."""

__all__ = ["NJIT", "NJIT_PARALLEL", "njit", "prange"]
