"""Options of ``method="condensed"`` (:class:`Options`), checked on construction."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcpgrain.solvers import SolverOptionError
from lcpgrain.solvers.condensed._cache import CondensationCache

__all__ = ["Options"]

#: methods of the condensed problem (option ``coarse``)
COARSE_METHODS = ("nsgs", "newton", "auto", "prox")

#: condensed contacts from which the coarse Newton gets 5 steps to beat NSGS (``coarse_fallback_check``)
BIG_COARSE = 2000

#: pivot threshold of the pivoted Cholesky of a scaled W_FF (``rank_tol``)
RANK_TOL = 1e-10


@dataclass(frozen=True)
class Options:
    """Options of ``method="condensed"``, checked on construction.

    The reasons behind the defaults, and what they were measured on, are in
    docs/tuning.md ("Condensation of rigid bonds").

    Attributes
    ----------
    coarse : str
        Method of the condensed problem: "auto" (NSGS, then Newton if NSGS stalls or
        hits ``coarse_iter``), "nsgs" (bounded cost), "newton" or "prox". Default "auto".
    coarse_iter : int
        Iteration cap of one coarse solve (sweeps for NSGS); the call's ``max_iter``
        caps the total over the rounds. Default 20000.
    rounds : int
        Condense-solve-recover rounds at most. Default 8.
    rank_tol : float
        Relative pivot threshold of the pivoted Cholesky of each scaled W_FF, in
        (0, 1e-2). Default 1e-10.
    fragment_sweeps : int
        Sweep cap of the NSGS on one fragment's bonds (r_E frozen); a fragment that
        does not reach its target within it is released. Default 300.
    tighten : float
        In (0, 1): while the residual left is on E, the next coarse tolerance is the
        current one times max(tighten, 0.5 tol / error). Default 0.1.
    polish_sweeps : int
        NSGS sweeps on the whole problem after the rounds when it is still above tol
        (0: none). Default 0.
    max_fragment : int
        Fragments of more contacts are not condensed (their dense W_FF costs
        ``(3 |F|)^3``). Default 400.
    merge : bool
        Merge the duplicate contacts of the condensed problem
        (:func:`lcpgrain.solvers.condensed._merge.merge_duplicates`). Default True.
    coarse_anderson : int
        Anderson memory of the coarse NSGS when ``coarse`` is "auto" (0: the plain
        sweep). Default 5.
    coarse_stall : int
        Stagnation window (sweeps) of the coarse NSGS when ``coarse`` is "auto",
        before its Newton. Default 5000.
    coarse_fallback_check : int or None
        ``fallback_check`` of the coarse ``auto``: its Newton is stopped after this many
        steps unless below NSGS's error by then. None (default): 5 on a condensed
        problem of 2,000 contacts or more, 50 below.
    coarse_fallback_below : int or None
        With ``coarse`` "auto": its fallback (Newton, and within a budget its rounds of
        restarts) only on condensed problems of fewer contacts; a larger one gets the
        NSGS phase alone (Anderson ``coarse_anderson``, window ``coarse_stall``), the
        rounds of the condensation doing the rest. None: always the whole ``auto``.
        Default :data:`BIG_COARSE` (why: docs/tuning.md, "Condensation of rigid bonds").
    cache : CondensationCache or None
        Fragment factorisations kept between calls (``info["cache"]`` counts this
        call's hits); None (default): every fragment is factorised.
    body_form : bool
        When the problem carries W's factors with the bodies' placement
        (:class:`lcpgrain.problem.BodyForm`) that have W's diagonal blocks (relative
        1e-8), build the condensed problem from the rigid clusters in the body form;
        fragments that are not rigid (rank of W_FF below 6 n - 6) then join E as
        cohesive contacts (``info["non_rigid"]``). ``info["body_form"]``: whether it
        was used. Default True.
    """

    coarse: str = "auto"
    coarse_iter: int = 20000
    rounds: int = 8
    rank_tol: float = RANK_TOL
    fragment_sweeps: int = 300
    tighten: float = 0.1
    polish_sweeps: int = 0
    max_fragment: int = 400
    merge: bool = True
    coarse_anderson: int = 5
    coarse_stall: int = 5000
    coarse_fallback_check: int | None = None
    coarse_fallback_below: int | None = BIG_COARSE
    cache: "CondensationCache | None" = None
    body_form: bool = True

    def __post_init__(self):
        if self.cache is not None and not isinstance(self.cache, CondensationCache):
            raise SolverOptionError(f"condensed option 'cache' must be a CondensationCache or None, "
                                    f"got {type(self.cache).__name__}")
        if self.coarse not in COARSE_METHODS:
            raise SolverOptionError(f"condensed option 'coarse' must be one of {COARSE_METHODS}, got {self.coarse!r}")
        for name in ("coarse_iter", "rounds", "fragment_sweeps", "max_fragment", "coarse_stall"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise SolverOptionError(f"condensed option '{name}' must be an integer >= 1, got {v!r}")
        for name in ("polish_sweeps", "coarse_anderson"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise SolverOptionError(f"condensed option '{name}' must be an integer >= 0, got {v!r}")
        v = self.coarse_fallback_below
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise SolverOptionError(f"condensed option 'coarse_fallback_below' must be None or an integer >= 1, "
                                    f"got {v!r}")
        v = self.coarse_fallback_check
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise SolverOptionError(f"condensed option 'coarse_fallback_check' must be None or an integer >= 1, "
                                    f"got {v!r}")
        if not (isinstance(self.rank_tol, float) and 0.0 < self.rank_tol < 1e-2):
            raise SolverOptionError(f"condensed option 'rank_tol' must be a float in (0, 1e-2), got {self.rank_tol!r}")
        for name in ("merge", "body_form"):
            if not isinstance(getattr(self, name), bool):
                raise SolverOptionError(f"condensed option '{name}' must be a bool, got {getattr(self, name)!r}")
        if not (isinstance(self.tighten, float) and 0.0 < self.tighten < 1.0):
            raise SolverOptionError(f"condensed option 'tighten' must be a float in (0, 1), got {self.tighten!r}")
