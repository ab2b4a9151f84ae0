"""Numba flags from one place: every kernel of lcpgrain is ``@njit(**NJIT)``."""
from numba import njit as _njit

#: cache compiled kernels on disk (short test and CLI start-up); no fastmath:
#: the solvers compare residuals near 1e-10 and need IEEE semantics.
NJIT = dict(cache=True, fastmath=False)


def njit(*args, **kw):
    """``numba.njit`` with lcpgrain's flags (:data:`NJIT`) unless overridden."""
    opts = {**NJIT, **kw}
    if args and callable(args[0]):
        return _njit(**opts)(args[0])
    return _njit(*args, **opts)
