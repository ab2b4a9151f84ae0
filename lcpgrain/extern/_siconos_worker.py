"""Standalone Siconos worker: solve one local fc3d problem with several Siconos solvers.

Run as::

    /usr/bin/python3 -I _siconos_worker.py IN.npz OUT.npz
    /usr/bin/python3 -I _siconos_worker.py --probe

``--probe`` imports everything a solve needs, solves one frictionless contact with
Siconos' NSGS and prints one JSON line ``{"numpy": ..., "scipy": ..., "siconos": ...}``
(the versions found); exit 0 only when that solve gives the known answer.

This script runs OUTSIDE lcpgrain's virtual environment, under the system Python
that can import Debian's ``python3-siconos`` (Siconos 4.4) with Debian's numpy. It
imports nothing from lcpgrain: only the standard library, numpy, scipy and siconos.

Input file (``IN.npz``, read with ``allow_pickle=False``)
---------------------------------------------------------
W_data : (nnz,) float64
    Values of W in CSC storage.
W_indices : (nnz,) int
    Row indices of W (CSC).
W_indptr : (n + 1,) int
    Column pointers of W (CSC).
W_shape : (2,) int
    ``(n, n)`` with ``n = 3 m``.
q : (n,) float64
    Free velocity, ``u = W r + q``; per contact ordered (n, t1, t2).
mu : (m,) float64
    Friction coefficients.
runs_json : 0-d str
    JSON list of runs, each ``{"solver": "NSGS" | "NSGS-FULL" | "NSGS-NSN" | "NSGS-PLI" |
    "FPP" | "PROX", "tol": float, "max_iter": int}`` with optional ``"repeat"`` (int >= 1,
    default 1: the call is timed that many times from the same start and the best wall
    time kept), ``"iparam"`` / ``"dparam"`` (``{"index": value}`` overrides of the top
    solver's option arrays, applied after tol and max_iter).
r0_<k> : (n,) float64, optional
    Initial reactions of run ``k`` (0-based); r = 0 when absent.

Output file (``OUT.npz``, written atomically: temporary file then rename)
-------------------------------------------------------------------------
results_json : 0-d str
    JSON list, one dict per run: ``solver, tol, max_iter, solver_id, local_solver_id,
    local_solver_name, info`` (0 = Siconos reports convergence), ``iterations``,
    ``error_siconos`` (Siconos' own final error, ``dparam[SICONOS_DPARAM_RESIDU]``),
    ``wall_s`` (best wall time of the ``fc3d_driver`` call alone, seconds),
    ``wall_s_all`` (every timed call), ``worker_peak_rss_mib`` (the worker's peak
    resident memory, MiB).
r_<k>, u_<k> : (n,) float64
    Reactions and velocities returned by Siconos for run ``k``.

Exit status: 0 on success; 2 on bad input (message on stderr); 1 on any other error
(traceback on stderr).
"""
import json
import os
import sys
import tempfile
import time

# This file sits beside lcpgrain/extern/siconos.py, which would shadow the real siconos
# package if the script folder were on sys.path (it is unless run with python -I).
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

# Solver name -> (top solver constant, NSGS local solver constant or None, preset
# iparam {index constant: value constant}). None keeps the local solver Siconos chooses
# by default: for NSGS in 4.4 it is SICONOS_FRICTION_3D_ONECONTACT_NSN_GP_HYBRID (565).
# NSGS by default stops on the LIGHT error ||r_k - r_k-1|| / ||r_k|| < tol and only then
# computes the full error (SICONOS_FRICTION_3D_NSGS_ERROR_EVALUATION_LIGHT_WITH_FULL_FINAL);
# "NSGS-FULL" evaluates the full fc3d error after every sweep and stops on it.
SOLVERS = {
    "NSGS": ("SICONOS_FRICTION_3D_NSGS", None, {}),
    "NSGS-FULL": ("SICONOS_FRICTION_3D_NSGS", None,
                  {"SICONOS_FRICTION_3D_IPARAM_ERROR_EVALUATION":
                   "SICONOS_FRICTION_3D_NSGS_ERROR_EVALUATION_FULL"}),
    "NSGS-NSN": ("SICONOS_FRICTION_3D_NSGS", "SICONOS_FRICTION_3D_ONECONTACT_NSN", {}),
    "NSGS-PLI": ("SICONOS_FRICTION_3D_NSGS",
                 "SICONOS_FRICTION_3D_ONECONTACT_ProjectionOnConeWithLocalIteration", {}),
    "FPP": ("SICONOS_FRICTION_3D_FPP", None, {}),
    "PROX": ("SICONOS_FRICTION_3D_PROX", None, {}),
}


class InputError(ValueError):
    """The input file does not describe a valid problem or run list."""


def _load_input(path):
    """Read and check the input file; return (W_csc, q, mu, runs, r0 by run index)."""
    with np.load(path, allow_pickle=False) as f:
        keys = set(f.files)
        need = {"W_data", "W_indices", "W_indptr", "W_shape", "q", "mu", "runs_json"}
        missing = sorted(need - keys)
        if missing:
            raise InputError(f"{path}: missing arrays {missing}")
        shape = tuple(int(s) for s in f["W_shape"])
        data = np.asarray(f["W_data"], dtype=np.float64)
        indices = np.asarray(f["W_indices"], dtype=np.int64)
        indptr = np.asarray(f["W_indptr"], dtype=np.int64)
        q = np.ascontiguousarray(f["q"], dtype=np.float64)
        mu = np.ascontiguousarray(f["mu"], dtype=np.float64)
        runs = json.loads(str(f["runs_json"]))
        r0 = {}
        for k in keys:
            if k.startswith("r0_"):
                r0[int(k[3:])] = np.array(f[k], dtype=np.float64)
    if len(shape) != 2 or shape[0] != shape[1] or shape[0] % 3 != 0 or shape[0] == 0:
        raise InputError(f"W must be square 3m x 3m with m >= 1, got shape {shape}")
    n = shape[0]
    m = n // 3
    if len(indptr) != n + 1:
        raise InputError(f"W_indptr has {len(indptr)} entries, expected n + 1 = {n + 1}")
    W = sp.csc_matrix((data, indices, indptr), shape=shape)
    if q.shape != (n,):
        raise InputError(f"q has shape {q.shape}, expected ({n},)")
    if mu.shape != (m,):
        raise InputError(f"mu has shape {mu.shape}, expected ({m},)")
    if not (np.all(np.isfinite(data)) and np.all(np.isfinite(q)) and np.all(np.isfinite(mu))):
        raise InputError("W, q and mu must be finite")
    if not isinstance(runs, list) or not runs:
        raise InputError("runs_json must be a non-empty JSON list")
    for k, run in enumerate(runs):
        if not isinstance(run, dict):
            raise InputError(f"run {k} is not a JSON object: {run!r}")
        if run.get("solver") not in SOLVERS:
            raise InputError(f"run {k}: unknown solver {run.get('solver')!r}; "
                             f"known: {sorted(SOLVERS)}")
        if not float(run.get("tol", -1.0)) > 0.0:
            raise InputError(f"run {k}: tol must be > 0, got {run.get('tol')!r}")
        if int(run.get("max_iter", 0)) < 1:
            raise InputError(f"run {k}: max_iter must be >= 1, got {run.get('max_iter')!r}")
        if int(run.get("repeat", 1)) < 1:
            raise InputError(f"run {k}: repeat must be >= 1, got {run.get('repeat')!r}")
        if k in r0 and r0[k].shape != (n,):
            raise InputError(f"r0_{k} has shape {r0[k].shape}, expected ({n},)")
    return W, q, mu, runs, r0


def _make_options(sn, run):
    """Build the SolverOptions of one run; return (options, solver_id, local_id)."""
    top_name, local_name, preset = SOLVERS[run["solver"]]
    solver_id = getattr(sn, top_name)
    options = sn.SolverOptions(solver_id)
    if local_name is not None:
        sn.solver_options_update_internal(options, 0, getattr(sn, local_name))
    for idx_name, val_name in preset.items():
        options.iparam[getattr(sn, idx_name)] = getattr(sn, val_name)
    options.iparam[sn.SICONOS_IPARAM_MAX_ITER] = int(run["max_iter"])
    options.dparam[sn.SICONOS_DPARAM_TOL] = float(run["tol"])
    for idx, val in (run.get("iparam") or {}).items():
        options.iparam[int(idx)] = int(val)
    for idx, val in (run.get("dparam") or {}).items():
        options.dparam[int(idx)] = float(val)
    local_id = -1
    if options.numberOfInternalSolvers > 0:
        local_id = int(sn.solver_options_get_internal_solver(options, 0).solverId)
    return options, int(solver_id), local_id


def _solve_all(W, q, mu, runs, r0):
    """Run every requested solve; return (list of result dicts, list of (r, u))."""
    import siconos.numerics as sn

    n = W.shape[0]
    m = n // 3
    Wc = sp.csc_matrix(W)
    Wc.sort_indices()
    # Siconos is built with 64-bit CSparse integers: give it int64 to avoid a copy.
    Wc.indices = Wc.indices.astype(np.int64)
    Wc.indptr = Wc.indptr.astype(np.int64)
    info_sbm, W_sbm = sn.SBM_from_csparse(3, Wc)
    if info_sbm != 0:
        raise RuntimeError(f"SBM_from_csparse failed with info {info_sbm}")
    # Keep q and mu alive as long as the problem: the wrapper may point at them.
    problem = sn.FrictionContactProblem(3, W_sbm, q, mu)
    if problem.numberOfContacts != m:
        raise RuntimeError(f"Siconos problem has {problem.numberOfContacts} contacts, "
                           f"expected {m}")
    results, arrays = [], []
    for k, run in enumerate(runs):
        start = r0.get(k, np.zeros(n))
        walls = []
        for _ in range(int(run.get("repeat", 1))):
            options, solver_id, local_id = _make_options(sn, run)
            r = np.array(start, dtype=np.float64, copy=True)
            u = np.zeros(n, dtype=np.float64)
            t0 = time.perf_counter()
            info = sn.fc3d_driver(problem, r, u, options)
            walls.append(time.perf_counter() - t0)
        results.append({
            "solver": run["solver"],
            "tol": float(run["tol"]),
            "max_iter": int(run["max_iter"]),
            "solver_id": solver_id,
            "local_solver_id": local_id,
            "local_solver_name": (sn.solver_options_id_to_name(local_id)
                                  if local_id >= 0 else ""),
            "info": int(info),
            "iterations": int(options.iparam[sn.SICONOS_IPARAM_ITER_DONE]),
            "error_siconos": float(options.dparam[sn.SICONOS_DPARAM_RESIDU]),
            "wall_s": float(min(walls)),
            "wall_s_all": [float(w) for w in walls],
        })
        arrays.append((r, u))
    return results, arrays


def _peak_rss_mib():
    """High-water resident memory of this process, MiB (VmHWM; NaN if unknown).

    getrusage's ru_maxrss is not used: Linux carries the parent's peak across
    fork + exec, so it would report the launching Python's memory.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _write_output(path, results, arrays):
    """Write OUT.npz atomically (temporary file in the same folder, then rename)."""
    payload = {"results_json": np.array(json.dumps(results))}
    for k, (r, u) in enumerate(arrays):
        payload[f"r_{k}"] = r
        payload[f"u_{k}"] = u
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".siconos_out_", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **payload)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _probe():
    """Solve u = 2 r_n - 1 (one contact, mu 0.5) with NSGS; print the versions; 0 if r_n = 0.5."""
    import scipy
    import siconos

    W = sp.csc_matrix(2.0 * np.eye(3))
    q = np.array([-1.0, 0.0, 0.0])
    results, arrays = _solve_all(W, q, np.array([0.5]), [{"solver": "NSGS", "tol": 1e-12, "max_iter": 10}], {})
    r = arrays[0][0]
    ok = results[0]["info"] == 0 and abs(r[0] - 0.5) < 1e-12 and abs(r[1]) + abs(r[2]) < 1e-12
    version = getattr(siconos, "version", None) or getattr(siconos, "__version__", None) or "unknown"
    print(json.dumps({"numpy": np.__version__, "scipy": scipy.__version__, "siconos": str(version),
                      "ok": bool(ok), "r": [float(x) for x in r]}))
    if not ok:
        sys.stderr.write(f"siconos worker: probe solve gave r = {r.tolist()}, info {results[0]['info']}; "
                         "expected r = [0.5, 0, 0], info 0\n")
    return 0 if ok else 1


def main(argv):
    """Entry point: ``argv = [IN.npz, OUT.npz]`` or ``["--probe"]``; returns the exit status."""
    if argv == ["--probe"]:
        return _probe()
    if len(argv) != 2:
        sys.stderr.write("usage: python3 _siconos_worker.py IN.npz OUT.npz | --probe\n")
        return 2
    try:
        W, q, mu, runs, r0 = _load_input(argv[0])
    except (InputError, OSError, ValueError, KeyError) as exc:
        sys.stderr.write(f"siconos worker: bad input: {exc}\n")
        return 2
    results, arrays = _solve_all(W, q, mu, runs, r0)
    peak = _peak_rss_mib()
    for res in results:
        res["worker_peak_rss_mib"] = peak
    _write_output(argv[1], results, arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
