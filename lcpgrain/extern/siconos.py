"""Bridge to Siconos (the peer NSCD code lcpgrain is benchmarked against).

Siconos is Debian's ``python3-siconos`` (4.4). It imports only under the system
interpreter (``/usr/bin/python3``) with Debian's numpy, never inside lcpgrain's
virtual environment, so every solve runs in a subprocess
(:mod:`lcpgrain.extern._siconos_worker`) and arrays travel through ``.npz`` files in a
temporary folder. This module imports only numpy, scipy and the standard library.

Solvers available by name (see :data:`SOLVERS`):

``"NSGS"``
    ``SICONOS_FRICTION_3D_NSGS`` with Siconos' default local solver (in 4.4:
    ``SICONOS_FRICTION_3D_ONECONTACT_NSN_GP_HYBRID``, id 565) and its default stopping
    test: the LIGHT error ||r_k - r_k-1|| / ||r_k|| < tol, then one full error at the
    end (``SICONOS_FRICTION_3D_NSGS_ERROR_EVALUATION_LIGHT_WITH_FULL_FINAL``). The
    light test is often far stricter than the fc3d error: at tol 1e-4 it may return
    an error of 1e-9 after hundreds of sweeps.
``"NSGS-FULL"``
    The same NSGS, stopping on the full fc3d error evaluated after every sweep
    (``iparam[SICONOS_FRICTION_3D_IPARAM_ERROR_EVALUATION] =
    SICONOS_FRICTION_3D_NSGS_ERROR_EVALUATION_FULL``): the like-for-like comparison
    with lcpgrain's NSGS, which stops on the same error.
``"NSGS-NSN"``
    NSGS with the one-contact nonsmooth Newton local solver
    ``SICONOS_FRICTION_3D_ONECONTACT_NSN`` (id 550).
``"NSGS-PLI"``
    NSGS with ``SICONOS_FRICTION_3D_ONECONTACT_ProjectionOnConeWithLocalIteration``
    (id 553).
``"FPP"``
    Fixed-point projection, ``SICONOS_FRICTION_3D_FPP`` (id 511).
``"PROX"``
    Proximal point, ``SICONOS_FRICTION_3D_PROX`` (id 502).

Siconos 4.4's own error (``error_siconos``) is the natural-map residual divided by
``max(||q||, ||r||, ||u||)``; re-measure with :func:`lcpgrain.residual.fc3d_error` to
compare with lcpgrain's figures.
"""
from __future__ import annotations

import functools
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp

__all__ = ["SOLVERS", "DEBIAN_PACKAGES", "SiconosUnavailable", "SiconosWorkerError", "siconos_available",
           "siconos_versions", "why_unavailable", "siconos_python", "run_siconos"]

#: Solver names understood by :func:`run_siconos`.
SOLVERS = ("NSGS", "NSGS-FULL", "NSGS-NSN", "NSGS-PLI", "FPP", "PROX")

#: Environment variable that overrides the interpreter able to import Siconos.
PYTHON_ENV_VAR = "LCPGRAIN_SICONOS_PYTHON"
_DEFAULT_PYTHON = "/usr/bin/python3"
_WORKER = Path(__file__).with_name("_siconos_worker.py")


class SiconosUnavailable(RuntimeError):
    """Siconos cannot be run on this machine (interpreter or package missing)."""


class SiconosWorkerError(RuntimeError):
    """The Siconos worker process failed; the message carries its stderr."""


def siconos_python() -> str:
    """Return the interpreter used to run Siconos.

    Returns
    -------
    str
        ``$LCPGRAIN_SICONOS_PYTHON`` when set, else ``/usr/bin/python3``.
    """
    return os.environ.get(PYTHON_ENV_VAR, _DEFAULT_PYTHON)


def _clean_env() -> dict[str, str]:
    """Environment for the system interpreter, without the venv's Python variables."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")}
    env["OMP_NUM_THREADS"] = env.get("OMP_NUM_THREADS", "1")
    return env


def _command(*args: str) -> list[str]:
    return _command_for(siconos_python(), *args)


def _command_for(python: str, *args: str) -> list[str]:
    # -I (isolated): ignore PYTHON* variables, no user site-packages (a pip-installed
    # numpy 2 in ~/.local would break Debian's Siconos build) and, above all, no script
    # folder on sys.path: the worker sits beside this file, named siconos.py, which
    # would shadow the real siconos package.
    return [python, "-I", *args]


#: Debian packages the worker needs under the system interpreter (it imports numpy, scipy
#: and siconos.numerics).
DEBIAN_PACKAGES = ("python3-siconos", "python3-scipy", "python3-numpy")


@functools.lru_cache(maxsize=None)
def _probe(python: str) -> tuple[bool, str, dict]:
    """Run the worker's ``--probe`` (its own imports and one known solve) under ``python``."""
    try:
        proc = subprocess.run(_command_for(python, str(_WORKER), "--probe"), capture_output=True, text=True,
                              timeout=60.0, env=_clean_env())
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{python}: {exc}", {}
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        return False, f"{python} -I _siconos_worker.py --probe failed: {tail[0]}", {}
    try:
        versions = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return False, f"{python} -I _siconos_worker.py --probe printed no JSON: {proc.stdout[-200:]!r}", {}
    return True, "", versions


def siconos_available() -> bool:
    """Tell whether Siconos can be run (cached per interpreter).

    Runs the worker's own probe once (``/usr/bin/python3 -I _siconos_worker.py --probe``,
    or the interpreter named by ``$LCPGRAIN_SICONOS_PYTHON``; 60 s timeout): every
    import the worker needs, then one contact solved by Siconos' NSGS and checked
    against its known answer.

    Returns
    -------
    bool
        True when the probe passes: the worker can solve.
    """
    return _probe(siconos_python())[0]


def siconos_versions() -> dict:
    """Versions seen by the probe under the system interpreter ({} when unavailable).

    Returns
    -------
    dict
        ``{"numpy": str, "scipy": str, "siconos": str, ...}``.
    """
    return {k: v for k, v in _probe(siconos_python())[2].items() if k in ("numpy", "scipy", "siconos")}


def why_unavailable() -> str:
    """Why :func:`siconos_available` is False ("" when Siconos is available).

    Returns
    -------
    str
        The failing command and the last line of its stderr.
    """
    return _probe(siconos_python())[1]


def _check_inputs(W, q, mu, runs) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, list[dict]]:
    if sp.issparse(W):
        Wc = sp.csc_matrix(W, dtype=np.float64)
    else:
        Wa = np.asarray(W, dtype=np.float64)
        if Wa.ndim != 2:
            raise ValueError(f"W must be a 2-D matrix, got an array of shape {Wa.shape}")
        Wc = sp.csc_matrix(Wa)
    n = Wc.shape[0]
    if Wc.shape[0] != Wc.shape[1] or n == 0 or n % 3 != 0:
        raise ValueError(f"W must be square 3m x 3m with m >= 1, got shape {Wc.shape}")
    m = n // 3
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.shape != (n,):
        raise ValueError(f"q has shape {q.shape}, expected ({n},) to match W {Wc.shape}")
    mu_a = np.asarray(mu, dtype=np.float64)
    if mu_a.ndim == 0:
        mu_a = np.full(m, float(mu_a))
    if mu_a.shape != (m,):
        raise ValueError(f"mu has shape {mu_a.shape}, expected ({m},) (one per contact)")
    if np.any(mu_a < 0):
        raise ValueError("mu must be >= 0")
    if not (np.all(np.isfinite(Wc.data)) and np.all(np.isfinite(q))
            and np.all(np.isfinite(mu_a))):
        raise ValueError("W, q and mu must be finite")
    if isinstance(runs, dict):
        raise TypeError("runs must be a list of dicts, got a single dict")
    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty: give at least one {solver, tol, max_iter}")
    clean = []
    for k, run in enumerate(runs):
        if not isinstance(run, dict):
            raise TypeError(f"runs[{k}] must be a dict, got {type(run).__name__}")
        solver = run.get("solver")
        if solver not in SOLVERS:
            raise ValueError(f"runs[{k}]: unknown Siconos solver {solver!r}; "
                             f"known: {', '.join(SOLVERS)}")
        tol = float(run.get("tol", np.nan))
        if not tol > 0:
            raise ValueError(f"runs[{k}]: tol must be > 0, got {run.get('tol')!r}")
        max_iter = run.get("max_iter")
        if max_iter is None or int(max_iter) < 1:
            raise ValueError(f"runs[{k}]: max_iter must be an int >= 1, got {max_iter!r}")
        item: dict[str, Any] = {"solver": solver, "tol": tol, "max_iter": int(max_iter)}
        if "repeat" in run:
            if int(run["repeat"]) < 1:
                raise ValueError(f"runs[{k}]: repeat must be >= 1, got {run['repeat']!r}")
            item["repeat"] = int(run["repeat"])
        for key in ("iparam", "dparam"):
            if run.get(key):
                item[key] = {str(int(i)): v for i, v in dict(run[key]).items()}
        r0 = run.get("r0")
        if r0 is not None:
            r0 = np.ascontiguousarray(r0, dtype=np.float64)
            if r0.shape != (n,):
                raise ValueError(f"runs[{k}]: r0 has shape {r0.shape}, expected ({n},)")
            item["r0"] = r0
        unknown = set(run) - {"solver", "tol", "max_iter", "repeat", "iparam", "dparam", "r0"}
        if unknown:
            raise ValueError(f"runs[{k}]: unknown keys {sorted(unknown)}")
        clean.append(item)
    return Wc, q, mu_a, clean


def run_siconos(W, q, mu, runs: Sequence[dict], timeout: float = 600.0) -> list[dict]:
    """Solve the local problem ``u = W r + q`` with Siconos, once per run.

    Parameters
    ----------
    W : (3m, 3m) scipy sparse matrix or array_like, float
        Delassus operator, contacts ordered (n, t1, t2).
    q : (3m,) array_like, float
        Free relative velocity.
    mu : (m,) array_like or float
        Friction coefficients (a scalar applies to every contact).
    runs : list of dict
        One dict per solve with keys ``solver`` (one of :data:`SOLVERS`), ``tol``
        (Siconos tolerance on its own error), ``max_iter`` (outer iterations), and
        optionally ``r0`` ((3m,) initial reactions; zero by default), ``repeat``
        (time the call that many times from the same start and keep the best; default
        1), ``iparam`` / ``dparam`` (``{index: value}`` overrides of Siconos' option
        arrays, for tuning).
    timeout : float, optional
        Seconds allowed for the whole worker process.

    Returns
    -------
    list of dict
        One dict per run, in order, with keys ``solver``, ``tol``, ``max_iter``,
        ``converged`` (bool, Siconos' ``info == 0``), ``info`` (int), ``iterations``
        (outer iterations done), ``wall_s`` (wall seconds of the ``fc3d_driver`` call
        alone, best over ``repeat``), ``wall_s_all`` (list), ``error_siconos``
        (Siconos' own final error), ``r`` and ``u`` ((3m,) float64 arrays),
        ``solver_id``, ``local_solver_id``, ``local_solver_name``,
        ``worker_peak_rss_mib`` (peak resident memory of the worker process, MiB).

    Raises
    ------
    SiconosUnavailable
        When the system interpreter cannot import ``siconos.numerics``.
    SiconosWorkerError
        (a :class:`RuntimeError`) when the worker fails, times out or writes no
        output; the message includes the worker's stderr.
    ValueError, TypeError
        When the problem or a run is malformed.
    """
    Wc, q, mu_a, clean = _check_inputs(W, q, mu, runs)
    if not siconos_available():
        raise SiconosUnavailable(
            "Siconos is not available: " + why_unavailable() + " (install Debian's "
            + " ".join(DEBIAN_PACKAGES) + "; it runs under /usr/bin/python3 only)")
    n = Wc.shape[0]
    Wc = Wc.copy()
    Wc.sum_duplicates()
    Wc.sort_indices()
    payload: dict[str, np.ndarray] = {
        "W_data": np.ascontiguousarray(Wc.data, dtype=np.float64),
        "W_indices": Wc.indices.astype(np.int64),
        "W_indptr": Wc.indptr.astype(np.int64),
        "W_shape": np.array(Wc.shape, dtype=np.int64),
        "q": q,
        "mu": mu_a,
    }
    spec = []
    for k, item in enumerate(clean):
        item = dict(item)
        r0 = item.pop("r0", None)
        if r0 is not None:
            payload[f"r0_{k}"] = r0
        spec.append(item)
    payload["runs_json"] = np.array(json.dumps(spec))

    with tempfile.TemporaryDirectory(prefix="lcpgrain_siconos_") as tmp:
        path_in = os.path.join(tmp, "in.npz")
        path_out = os.path.join(tmp, "out.npz")
        np.savez(path_in, **payload)
        cmd = _command(str(_WORKER), path_in, path_out)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  env=_clean_env(), cwd=tmp)
        except subprocess.TimeoutExpired as exc:
            err = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) \
                else (exc.stderr or "")
            raise SiconosWorkerError(
                f"Siconos worker timed out after {timeout:g} s ({len(spec)} runs, "
                f"m = {n // 3} contacts); stderr:\n{err.strip()}") from None
        except OSError as exc:
            raise SiconosUnavailable(f"cannot start {cmd[0]}: {exc}") from exc
        if proc.returncode != 0:
            raise SiconosWorkerError(
                f"Siconos worker failed with exit status {proc.returncode} "
                f"(negative = killed by signal); stderr:\n{proc.stderr.strip()}\n"
                f"stdout tail:\n{proc.stdout.strip()[-2000:]}")
        if not os.path.exists(path_out):
            raise SiconosWorkerError(
                f"Siconos worker exited 0 but wrote no {path_out}; stderr:\n"
                f"{proc.stderr.strip()}")
        with np.load(path_out, allow_pickle=False) as f:
            meta = json.loads(str(f["results_json"]))
            arrays = [(np.array(f[f"r_{k}"]), np.array(f[f"u_{k}"]))
                      for k in range(len(meta))]
    if len(meta) != len(spec):
        raise SiconosWorkerError(f"Siconos worker returned {len(meta)} results for "
                                 f"{len(spec)} runs")
    results = []
    for item, (r, u) in zip(meta, arrays):
        item = dict(item)
        item["converged"] = item["info"] == 0
        item["r"] = r
        item["u"] = u
        results.append(item)
    return results
