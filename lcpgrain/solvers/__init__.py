"""Solvers behind one entry point, scipy style.

``solve(problem, method="auto", tol=1e-8, ..., options=None, **kw) -> SolveResult``.
Methods are registered by name (:func:`registered`; :func:`methods` lists those whose
back end is installed); each lives in its own module and is imported on first use.
A method's options are given as keywords or as one frozen object of its ``Options``
class, checked when it is built. Unknown methods or options raise.

Every method stops on, and reports, the same error (:func:`lcpgrain.residual.fc3d_error`).
"""
from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import math
import time
from dataclasses import dataclass, field

import numpy as np

from lcpgrain.problem import ContactProblem, GlobalContactProblem, ProblemError
from lcpgrain.residual import fc3d_error

__all__ = ["SolveResult", "solve", "methods", "registered", "register", "SolverOptionError", "finish",
           "make_options", "options_from", "check_option_types"]


class SolverOptionError(ValueError):
    """An unknown method, an unknown option, or an option with a bad value."""


class _Formatted:
    """A message kept as (format, args) until it is read: formatting floats is a large part of a
    short call's fixed cost (docs/tuning.md, "NSGS"), and most messages are never read."""

    __slots__ = ("fmt", "args")

    def __init__(self, fmt: str, args: tuple):
        self.fmt, self.args = fmt, args


class _Message:
    """Descriptor of :attr:`SolveResult.message`: a str, a :class:`_Formatted` is formatted on first read.

    A required field: ``__get__`` on the class raises AttributeError, which tells
    :mod:`dataclasses` that the field has no default.
    """

    def __get__(self, obj, cls=None):
        if obj is None:
            raise AttributeError("message")
        m = obj.__dict__["_message"]
        if m.__class__ is _Formatted:
            m = obj.__dict__["_message"] = m.fmt % m.args
        return m

    def __set__(self, obj, value):
        obj.__dict__["_message"] = value


@dataclass
class SolveResult:
    """What every solver returns.

    Attributes
    ----------
    r : (3m,) ndarray
        Reaction impulses, N s, ordered (n, t1, t2) per contact.
    u : (3m,) ndarray
        Relative velocities u = W r + q, m/s.
    error : float
        Siconos 4.4 fc3d error (normalised by max(||q||, ||r||, ||u||)).
    error_q : float
        The same residual normalised by ||q|| (Acary et al. 2018).
    iterations : int
        Sweeps (NSGS), Newton steps, or outer fixed-point steps (Clarabel).
    converged : bool
        ``error <= tol``.
    status : str
        "converged", "max_iter", "time_limit", "stalled", "no_contacts" or "failed".
    message : str
        A sentence for people.
    wall_s : float
        Wall time of the solve, seconds (conversion from a global form included).
    history : list of (float, float)
        (seconds since start, error) at each full error check.
    method : str
        The method called ("auto" for auto, whose ``info["final_method"]`` names the
        method of the phase that produced r).
    info : dict
        Method-specific details (e.g. Clarabel's status per outer step).
    """

    r: np.ndarray
    u: np.ndarray
    error: float
    error_q: float
    iterations: int
    converged: bool
    status: str
    message: str = _Message()
    wall_s: float
    history: list = field(default_factory=list)
    method: str = ""
    info: dict = field(default_factory=dict)

    def scalars(self) -> dict:
        """The scalar fields, for JSON output."""
        return {"method": self.method, "converged": bool(self.converged), "status": self.status,
                "error": float(self.error), "error_q": float(self.error_q),
                "iterations": int(self.iterations), "wall_s": float(self.wall_s), "message": self.message}


# name -> "module:function"; a solver function has the signature
#   fn(problem: ContactProblem | GlobalContactProblem, *, tol, max_iter, r0, time_limit, history, **options)
#       -> SolveResult
# and declares ``fn.accepts_global = True`` if it takes the global form itself, and
# ``fn.options_class = cls`` if it takes its options as one object ``options=cls(...)``.
_REGISTRY: dict[str, str] = {
    "nsgs": "lcpgrain.solvers.nsgs:solve_nsgs",
    "prox": "lcpgrain.solvers.nsgs:solve_prox",
    "newton": "lcpgrain.solvers.newton:solve_newton",
    "auto": "lcpgrain.solvers.auto:solve_auto",
    "condensed": "lcpgrain.solvers.condensed:solve_condensed",
    "clarabel": "lcpgrain.solvers.clarabel:solve_clarabel",
    "clarabel+nsgs": "lcpgrain.solvers.clarabel:solve_clarabel_polished",
    "cvxpy": "lcpgrain.solvers.cvxpy_ref:solve_cvxpy",
}
# name -> the packages a method's back end needs besides lcpgrain's own
_REQUIRES: dict[str, tuple[str, ...]] = {"clarabel": ("clarabel",), "clarabel+nsgs": ("clarabel",),
                                         "cvxpy": ("cvxpy",)}


def register(name: str, target: str, requires: tuple[str, ...] = ()) -> None:
    """Register a solver ``"module:function"`` under ``name``; ``requires``: the packages it needs."""
    _REGISTRY[name] = target
    _REQUIRES[name] = tuple(requires)


def registered() -> tuple[str, ...]:
    """Names of every registered method, whether its back end is installed or not."""
    return tuple(_REGISTRY)


_LOADED: dict = {}   # (name, target) -> solver function, so a call does no import machinery


def _found(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _load(name: str):
    target = _REGISTRY.get(name)
    fn = _LOADED.get((name, target))
    if fn is not None:
        return fn
    if target is None:
        raise SolverOptionError(f"unknown method '{name}'; known methods: {', '.join(methods())}")
    missing = [pkg for pkg in _REQUIRES.get(name, ()) if not _found(pkg)]
    if missing:
        raise SolverOptionError(f"method '{name}' is not available: No module named '{missing[0]}'")
    mod, attr = target.split(":")
    try:
        fn = getattr(importlib.import_module(mod), attr)
    except ModuleNotFoundError as exc:
        raise SolverOptionError(f"method '{name}' is not available: {exc}") from None
    _LOADED[(name, target)] = fn
    return fn


def methods() -> list[str]:
    """Names of the registered methods whose modules and back-end packages are installed."""
    return [name for name, target in _REGISTRY.items()
            if _found(target.split(":")[0]) and all(_found(pkg) for pkg in _REQUIRES.get(name, ()))]


_FIELDS: dict = {}
_KINDS: dict = {}


def _kinds(cls) -> tuple:
    """(name, kind, nullable) per field of the options dataclass ``cls``: the kind ("bool",
    "int", "float", "str", or another type name, unchecked) from the default, or from the
    annotation when the default is None; nullable when the annotation allows None."""
    out = _KINDS.get(cls)
    if out is None:
        rows = []
        for f in dataclasses.fields(cls):
            default = f.default
            if default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            ann = str(f.type)
            nullable = "None" in [a.strip() for a in ann.split("|")]
            if default is None or default is dataclasses.MISSING:
                rows.append((f.name, next((k for k in ("bool", "int", "float", "str") if k in ann.split("|")[0]),
                                          None), nullable))
            else:
                rows.append((f.name, type(default).__name__, nullable))
        out = _KINDS[cls] = tuple(rows)
    return out


def make_options(cls, method: str, options: dict):
    """Build the dataclass ``cls`` from ``options``; unknown keys raise SolverOptionError."""
    if not options:
        return cls()
    known = _FIELDS.get(cls)
    if known is None:
        known = _FIELDS[cls] = frozenset(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(options) - known)
    if unknown:
        raise SolverOptionError(f"unknown option(s) {unknown} for method '{method}'; "
                                f"known: {', '.join(sorted(known)) or 'none'}")
    for name, kind, nullable in _kinds(cls):
        if name in options:
            _check_option_type(method, name, kind, nullable, options[name])
    return cls(**options)


def check_option_types(obj, method: str) -> None:
    """Raise SolverOptionError when a field of the options dataclass ``obj`` has not the kind of
    its default (bool, int, float (not NaN) or str; None where the annotation allows it)."""
    for name, kind, nullable in _kinds(type(obj)):
        _check_option_type(method, name, kind, nullable, getattr(obj, name))


def options_from(cls, method: str, options, kw: dict):
    """The options of a call: ``options`` (an instance of exactly ``cls``) or ``cls(**kw)``, not both."""
    if options is None:
        return make_options(cls, method, kw)
    if type(options) is not cls:
        raise SolverOptionError(f"options of method '{method}' must be a {cls.__module__}.{cls.__qualname__}, "
                                f"got {type(options).__module__}.{type(options).__qualname__}")
    if kw:
        raise SolverOptionError(f"method '{method}' got both options= and the keyword option(s) {sorted(kw)}; "
                                f"give them in one of the two forms")
    return options


def _check_option_type(method: str, name: str, kind, nullable: bool, value) -> None:
    """An option's value must have the kind of its field (:func:`_kinds`)."""
    if value is None and nullable:
        return
    is_bool = isinstance(value, (bool, np.bool_))
    if kind == "bool":
        ok = is_bool
    elif kind == "int":
        ok = isinstance(value, (int, np.integer)) and not is_bool
    elif kind == "float":
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not is_bool and not math.isnan(value)
    elif kind == "str":
        ok = isinstance(value, str)
    else:
        return
    if not ok:
        raise SolverOptionError(f"option '{name}' of method '{method}' must be {'an' if kind == 'int' else 'a'} "
                                f"{kind}{' (not NaN)' if kind == 'float' else ''}, got {value!r}")


# the message of each status, %-formatted with (error, tol, iterations) or (error, iterations)
_MESSAGES = {"converged": ("converged to %.2e <= tol %.1e in %d iterations", True),
             "max_iter": ("not converged: error %.2e > tol %.1e after %d iterations", True),
             "time_limit": ("time limit reached: error %.2e after %d iterations", False),
             "stalled": ("stalled at error %.2e after %d iterations", False)}


def finish(problem: ContactProblem, r: np.ndarray, *, tol: float, iterations: int, status: str | None,
           t0: float, history: list, method: str, message: str = "", info: dict | None = None,
           u: np.ndarray | None = None, errors: tuple[float, float] | None = None) -> SolveResult:
    """Build a SolveResult: measure the error of r once more, set converged and status.

    ``u`` and ``errors`` may be passed when the solver has just computed them for
    this very r with :func:`lcpgrain.residual` (the NSGS kernel does); otherwise
    they are computed here. A non-finite r or u gives a non-finite error, hence
    status "failed".
    """
    r = np.ascontiguousarray(r, dtype=np.float64)
    if u is None:
        u = problem.velocity(r)
        errors = None
    err, err_q = fc3d_error(problem, r, u) if errors is None else errors
    err, err_q = float(err), float(err_q)
    iterations = int(iterations)
    finite = math.isfinite(err) and math.isfinite(err_q)
    converged = finite and err <= tol
    if not finite:
        status, message = "failed", message or "non-finite reactions"
    elif converged:
        status = "converged"
    elif status is None or status == "converged":
        status = "max_iter"
    if not message:  # only the message needed is formatted
        fmt = _MESSAGES.get(status)
        if fmt is None:
            message = status
        else:
            message = _Formatted(fmt[0], (err, tol, iterations) if fmt[1] else (err, iterations))
    return SolveResult(r, u, err, err_q, iterations, converged, status, message, time.perf_counter() - t0,
                       history, method, info or {})


def _check_common(tol, max_iter, time_limit, r0, m, history=True):
    if isinstance(tol, (bool, np.bool_)) or not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise SolverOptionError(f"tol must be a positive finite number, got {tol!r}")
    if max_iter is not None and (isinstance(max_iter, (bool, np.bool_)) or not isinstance(max_iter, (int, np.integer))
                                 or max_iter < 1):
        raise SolverOptionError(f"max_iter must be a positive integer, got {max_iter!r}")
    if time_limit is not None and (isinstance(time_limit, (bool, np.bool_)) or
                                   not (isinstance(time_limit, (int, float)) and time_limit > 0)):
        raise SolverOptionError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if not isinstance(history, (bool, np.bool_)):
        raise SolverOptionError(f"history must be True or False, got {history!r}")
    if r0 is not None:
        try:
            r0 = np.asarray(r0, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise SolverOptionError(f"r0 must be a numeric array of {3 * m} entries, got {type(r0).__name__}") from None
        if r0.size != 3 * m:
            raise SolverOptionError(f"r0 has {r0.size} entries, expected {3 * m}")
        if not np.all(np.isfinite(r0)):
            raise SolverOptionError("r0 has non-finite entries")
    return r0


def solve(problem, method: str = "auto", tol: float = 1e-8, max_iter: int | None = None, r0=None,
          time_limit: float | None = None, history: bool = True, options=None, **kw) -> SolveResult:
    """Solve a frictional-contact problem.

    Parameters
    ----------
    problem : ContactProblem or GlobalContactProblem
        The problem; a global one is condensed to the local form for local methods
        (the condensation time is part of ``wall_s``).
    method : str
        A name from :func:`methods`: "nsgs" (block Gauss-Seidel, bipotential local
        step), "prox" (proximal point around NSGS), "newton" (semismooth Newton),
        "auto" (NSGS, switching on stagnation; the default), "condensed" (rigid-fragment
        condensation of bonded problems), "clarabel", "clarabel+nsgs", "cvxpy".
    tol : float
        Target on the Siconos 4.4 error (see :mod:`lcpgrain.residual`).
    max_iter : int, optional
        Iteration cap (sweeps, Newton steps, outer steps); the method's default if None.
        For "auto" a ``max_iter`` or a ``time_limit`` is a budget that it spends on
        restarts until tol is met (:mod:`lcpgrain.solvers.auto`); ``max_iter`` then caps
        the total of its phases' iterations.
    r0 : (3m,) array, optional
        Warm start (e.g. the previous step's reactions).
    time_limit : float, optional
        Wall-time limit in seconds; the best iterate so far is returned with
        status "time_limit" (also when that iterate came from an earlier phase that
        ended otherwise, e.g. NSGS stalled before auto's fallback ran out of time:
        ``info["status_of_best_phase"]`` then keeps that phase's status).
    history : bool
        Record (time, error) at every full error check.
    options : dataclass, optional
        The method's options as one object, e.g. ``lcpgrain.solvers.nsgs.Options(omega=1.2)``
        (exactly the class of the method; not together with keyword options).
    **kw
        Method-specific options as keywords (see each solver's ``Options``); unknown ones raise.

    Returns
    -------
    SolveResult

    Raises
    ------
    SolverOptionError
        Unknown method or option, bad tolerance, bad r0, an options object of another
        method, or both ``options`` and keyword options.
    ProblemError
        If ``problem`` is not a problem object.
    """
    if not isinstance(problem, (ContactProblem, GlobalContactProblem)):
        raise ProblemError(f"problem must be a ContactProblem or GlobalContactProblem, got {type(problem).__name__}")
    if not isinstance(method, str):
        raise SolverOptionError(f"method must be a name (str), got {method!r}; known methods: {', '.join(methods())}")
    fn = _load(method)
    if options is not None:
        cls = getattr(fn, "options_class", None)
        if cls is None:
            raise SolverOptionError(f"method '{method}' takes its options as keywords only, not options=")
        options_from(cls, method, options, kw)   # raises on another class, or keywords as well
        kw = {"options": options}
    m = problem.m
    if not (tol.__class__ is float and 0.0 < tol < math.inf and max_iter is None and time_limit is None
            and r0 is None and history.__class__ is bool):   # else the checks in full
        r0 = _check_common(tol, max_iter, time_limit, r0, m, history)
    t0 = time.perf_counter()
    if m == 0:
        z = np.zeros(0)
        return SolveResult(z, z.copy(), 0.0, 0.0, 0, True, "no_contacts", "no contacts: nothing to solve",
                           time.perf_counter() - t0, [], method)
    if isinstance(problem, GlobalContactProblem) and not getattr(fn, "accepts_global", False):
        problem = problem.local_form()
    res = fn(problem, tol=float(tol), max_iter=max_iter, r0=r0, time_limit=time_limit, history=history, **kw)
    res.wall_s = time.perf_counter() - t0
    if (time_limit is not None and res.wall_s >= time_limit and not res.converged
            and res.status not in ("time_limit", "failed")):
        # the limit cut the solve (e.g. auto's fallback phase) though the best iterate came from
        # a phase that ended otherwise: the status says what stopped the call
        res.info["status_of_best_phase"] = res.status
        res.status = "time_limit"
        res.message = f"time limit {time_limit:g} s reached: {res.message}"
    return res
