"""Non-smooth block Gauss-Seidel (NSGS) with an exact local solve, and PROX around it.

NSGS (Jean & Moreau 1992; Acary & Brogliato 2008, ch. 13) sweeps the contacts;
for contact a it freezes the others and solves the 3x3 local problem

    u_a = W_aa r_a + b_a,   b_a = q_a + sum_{b != a} W_ab r_b,
    r_a + c_a e_n in K_mu,  u_a + mu ||u_t,a|| e_n in K_mu*,  complementarity.

With the shift r~ = r + c e_n, the local problem reads u = A r~ + b~ with
b~ = b - c A e_n, a plain Coulomb problem. Its exact solution is one of
(tried in this order, as in the calibration prototype of NOTES.md):

* take-off: b~_n >= 0  ->  r~ = 0;
* stick: r~ = -A^-1 b~ (u = 0), valid when r~ lies in K_mu;
* slide: r~ = r_n (1, mu cos(theta), mu sin(theta)), u_n = 0 and u_t = -lambda
  (cos theta, sin theta) with lambda >= 0. For a given theta, r_n follows from
  u_n = 0; a scalar Newton on theta solves u_t x d(theta) = 0 (bracketing and
  bisection as fallback, then De Saxcé's projection r <- P_K(r - rho u_hat)
  with local iterations as the last resort).

Frictionless contacts (mu = 0) are 1-D LCPs: only the normal row is touched.

PROX (proximal point; Rockafellar 1976, Siconos' fc3d_proximal) solves a sequence
of regularised problems W + sigma I, q - sigma r_k by the same sweep, each
warm-started; r_k -> r*, and each subproblem is well conditioned even where W
is rank-deficient.

Stopping: the full Siconos error (:mod:`lcpgrain.residual`) is computed at
checkpoints chosen from the observed convergence rate (every sweep at first,
then about half the predicted remaining sweeps, capped), so it costs a small
fraction of the sweeps.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from lcpgrain._numba import njit
from lcpgrain.laws import _proj_cone
from lcpgrain.residual import _errors
from lcpgrain.solvers import finish, make_options

__all__ = ["Options", "ProxOptions", "solve_nsgs", "solve_prox"]

# status codes of the kernel
_CONVERGED, _MAX_ITER, _TIME_LIMIT, _STALLED = 0, 1, 2, 3
_STATUS = {0: "converged", 1: "max_iter", 2: "time_limit", 3: "stalled"}


@dataclass
class Options:
    """NSGS options.

    Attributes
    ----------
    omega : float
        Relaxation in (0, 2): r_a <- omega r_a_new + (1 - omega) r_a_old. 1 = plain GS.
    max_check : int
        Largest number of sweeps between two full error checks.
    stall_sweeps : int
        Declare "stalled" when the best error has not halved within this many sweeps.
    predict_sweeps : int
        If > 0, declare "stalled" as soon as the convergence rate observed over the
        last half of the sweeps predicts more than this many further sweeps to reach
        tol (used by ``auto`` to hand slow problems to a global method early).
    order : str
        "natural" or "reverse" (alternate sweep directions: "symmetric").
    """

    omega: float = 1.0
    max_check: int = 25
    stall_sweeps: int = 2000
    predict_sweeps: int = 0
    order: str = "natural"


@dataclass
class ProxOptions(Options):
    """PROX options (the NSGS ones plus the proximal parameter).

    Attributes
    ----------
    alpha : float
        sigma = alpha * mean(diag W): the proximal regularisation, 1/kg.
    inner_factor : float
        Each inner NSGS solve stops at error <= inner_factor * (current outer error).
    shrink : float
        sigma <- shrink * sigma after an outer step whose inner solve converged and
        whose error fell; sigma <- sigma / shrink when the inner solve did not converge.
    max_inner : int
        Sweep cap of an inner solve.
    """

    alpha: float = 0.1
    inner_factor: float = 0.1
    max_inner: int = 200
    shrink: float = 0.5


@njit
def _now():
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


@njit
def _inv3(A, out):
    """Inverse of a 3x3 (Cramer); returns False if singular."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    c00 = e * i - f * h
    c01 = f * g - d * i
    c02 = d * h - e * g
    det = a * c00 + b * c01 + c * c02
    scale = abs(a) + abs(e) + abs(i)
    if scale == 0.0 or abs(det) <= 1e-14 * scale * scale * scale:
        return False
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (c * h - b * i) * inv
    out[1, 1] = (a * i - c * g) * inv
    out[2, 1] = (b * g - a * h) * inv
    out[0, 2] = (b * f - c * e) * inv
    out[1, 2] = (c * d - a * f) * inv
    out[2, 2] = (a * e - b * d) * inv
    return True


@njit
def _prepare(dblocks, has_diag, sigma, Ad, Ainv, ok):
    """A_a = W_aa + sigma I and their inverses (for the stick test)."""
    m = dblocks.shape[0]
    for a in range(m):
        for i in range(3):
            for j in range(3):
                Ad[a, i, j] = dblocks[a, i, j]
            Ad[a, i, i] += sigma
        ok[a] = has_diag[a] and _inv3(Ad[a], Ainv[a])


@njit(inline="always")
def _slide_eval(A, a, b0, b1, b2, mu, c, s):
    """Sliding branch at direction d = (c, s): D, r_n, g = u_t x d, dg/dtheta, lambda."""
    A00 = A[a, 0, 0]
    D = A00 + mu * (A[a, 0, 1] * c + A[a, 0, 2] * s)
    rn = -b0 / D
    A1 = A[a, 1, 0] + mu * (A[a, 1, 1] * c + A[a, 1, 2] * s)
    A2 = A[a, 2, 0] + mu * (A[a, 2, 1] * c + A[a, 2, 2] * s)
    ut1 = rn * A1 + b1
    ut2 = rn * A2 + b2
    g = -ut1 * s + ut2 * c
    dD = mu * (-A[a, 0, 1] * s + A[a, 0, 2] * c)
    drn = b0 * dD / (D * D)
    dA1 = mu * (-A[a, 1, 1] * s + A[a, 1, 2] * c)
    dA2 = mu * (-A[a, 2, 1] * s + A[a, 2, 2] * c)
    dut1 = drn * A1 + rn * dA1
    dut2 = drn * A2 + rn * dA2
    lam = -(ut1 * c + ut2 * s)
    dg = -dut1 * s + dut2 * c + lam
    return D, rn, g, dg, lam


@njit
def _local_projection(A, a, b0, b1, b2, mu, x, iters):
    """De Saxcé's fixed point x <- P_K(x - rho u_hat), rho from A (fallback)."""
    rho = 1.0 / (abs(A[a, 0, 0]) + abs(A[a, 1, 1]) + abs(A[a, 2, 2]))
    x0, x1, x2 = x[0], x[1], x[2]
    for _ in range(iters):
        u0 = A[a, 0, 0] * x0 + A[a, 0, 1] * x1 + A[a, 0, 2] * x2 + b0
        u1 = A[a, 1, 0] * x0 + A[a, 1, 1] * x1 + A[a, 1, 2] * x2 + b1
        u2 = A[a, 2, 0] * x0 + A[a, 2, 1] * x1 + A[a, 2, 2] * x2 + b2
        un = u0 + mu * math.sqrt(u1 * u1 + u2 * u2)
        y0, y1, y2 = _proj_cone(x0 - rho * un, x1 - rho * u1, x2 - rho * u2, mu)
        dx = abs(y0 - x0) + abs(y1 - x1) + abs(y2 - x2)
        x0, x1, x2 = y0, y1, y2
        if dx <= 1e-15 * (abs(x0) + abs(x1) + abs(x2)):
            break
    x[0], x[1], x[2] = x0, x1, x2


@njit(inline="always")
def _local_solve(A, Ai, okinv, a, b0, b1, b2, mu, x, stats):
    """Exact solution of the 3x3 Coulomb problem u = A_a x + b; x in/out (warm start).

    ``stats`` counts the branch taken: take-off, stick, slide (Newton),
    slide (bracketing), projection fallback.
    """
    if b0 >= 0.0:  # take-off
        x[0] = 0.0
        x[1] = 0.0
        x[2] = 0.0
        stats[0] += 1
        return
    # initial sliding direction: the previous reaction's if it was sliding, else the stick one's
    c = x[1]
    s = x[2]
    nprev = math.sqrt(c * c + s * s)
    prev_slides = nprev > 0.0 and nprev >= mu * x[0] * (1.0 - 1e-9)
    if okinv[a]:  # stick
        s0 = -(Ai[a, 0, 0] * b0 + Ai[a, 0, 1] * b1 + Ai[a, 0, 2] * b2)
        s1 = -(Ai[a, 1, 0] * b0 + Ai[a, 1, 1] * b1 + Ai[a, 1, 2] * b2)
        s2 = -(Ai[a, 2, 0] * b0 + Ai[a, 2, 1] * b1 + Ai[a, 2, 2] * b2)
        nt = math.sqrt(s1 * s1 + s2 * s2)
        if s0 >= 0.0 and nt <= mu * s0:
            x[0] = s0
            x[1] = s1
            x[2] = s2
            stats[1] += 1
            return
        if not prev_slides and nt > 0.0:
            c = s1
            s = s2
            nprev = nt
    if nprev == 0.0:
        c = -b1
        s = -b2
        nprev = math.sqrt(c * c + s * s)
        if nprev == 0.0:
            c = 1.0
            s = 0.0
            nprev = 1.0
    c /= nprev
    s /= nprev
    # slide: scalar Newton on the angle of d = (c, s); the step rotates d by atan(step)
    scale = abs(b0) + abs(b1) + abs(b2)
    for _ in range(30):
        D, rn, g, dg, lam = _slide_eval(A, a, b0, b1, b2, mu, c, s)
        if D <= 0.0:
            break
        if abs(g) <= 1e-13 * scale:
            if lam >= -1e-13 * scale and rn >= 0.0:
                x[0] = rn
                x[1] = mu * rn * c
                x[2] = mu * rn * s
                stats[2] += 1
                return
            break
        if dg == 0.0:
            break
        step = -g / dg
        if step > 0.8:
            step = 0.8
        elif step < -0.8:
            step = -0.8
        c2 = c - step * s
        s2 = s + step * c
        nn = math.sqrt(c2 * c2 + s2 * s2)
        c = c2 / nn
        s = s2 / nn
    # bracket g on a ring of angles, bisect where lambda >= 0
    nring = 48
    prev_th = 0.0
    prev_g = 0.0
    prev_valid = False
    for k in range(nring + 1):
        t = -math.pi + 2.0 * math.pi * k / nring
        D, rn, g, dg, lam = _slide_eval(A, a, b0, b1, b2, mu, math.cos(t), math.sin(t))
        valid = D > 0.0 and lam >= 0.0
        if valid and prev_valid and g * prev_g <= 0.0:
            lo = prev_th
            hi = t
            glo = prev_g
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                D, rn, gm, dg, lam = _slide_eval(A, a, b0, b1, b2, mu, math.cos(mid), math.sin(mid))
                if gm * glo <= 0.0:
                    hi = mid
                else:
                    lo = mid
                    glo = gm
            th = 0.5 * (lo + hi)
            c = math.cos(th)
            s = math.sin(th)
            D, rn, g, dg, lam = _slide_eval(A, a, b0, b1, b2, mu, c, s)
            if D > 0.0 and rn >= 0.0 and lam >= -1e-12 * scale:
                x[0] = rn
                x[1] = mu * rn * c
                x[2] = mu * rn * s
                stats[3] += 1
                return
        prev_th = t
        prev_g = g
        prev_valid = valid
    stats[4] += 1
    _local_projection(A, a, b0, b1, b2, mu, x, 500)


@njit
def _velocity(indptr, indices, data, dblocks, q, r, u, sigma):
    """u = (W + sigma I) r + q, W given as off-diagonal block-CSR plus diagonal blocks."""
    m = indptr.shape[0] - 1
    for a in range(m):
        o = 3 * a
        r0 = r[o]
        r1 = r[o + 1]
        r2 = r[o + 2]
        u0 = q[o] + (dblocks[a, 0, 0] + sigma) * r0 + dblocks[a, 0, 1] * r1 + dblocks[a, 0, 2] * r2
        u1 = q[o + 1] + dblocks[a, 1, 0] * r0 + (dblocks[a, 1, 1] + sigma) * r1 + dblocks[a, 1, 2] * r2
        u2 = q[o + 2] + dblocks[a, 2, 0] * r0 + dblocks[a, 2, 1] * r1 + (dblocks[a, 2, 2] + sigma) * r2
        for k in range(indptr[a], indptr[a + 1]):
            bb = 3 * indices[k]
            r0 = r[bb]
            r1 = r[bb + 1]
            r2 = r[bb + 2]
            u0 += data[k, 0, 0] * r0 + data[k, 0, 1] * r1 + data[k, 0, 2] * r2
            u1 += data[k, 1, 0] * r0 + data[k, 1, 1] * r1 + data[k, 1, 2] * r2
            u2 += data[k, 2, 0] * r0 + data[k, 2, 1] * r1 + data[k, 2, 2] * r2
        u[o] = u0
        u[o + 1] = u1
        u[o + 2] = u2


@njit
def _sweep(indptr, indices, data, Ad, Ainv, okinv, q, mu, c, has_c, r, omega, reverse, x, stats):
    """One Gauss-Seidel sweep over contacts; returns sum ||dr_a||^2."""
    m = indptr.shape[0] - 1
    dsum = 0.0
    for ii in range(m):
        a = m - 1 - ii if reverse else ii
        mua = mu[a]
        ca = c[a] if has_c else 0.0
        o = 3 * a
        if mua == 0.0:
            # 1-D LCP on the normal row only: no tangential work at all
            b0 = q[o]
            for k in range(indptr[a], indptr[a + 1]):
                bb = 3 * indices[k]
                b0 += data[k, 0, 0] * r[bb] + data[k, 0, 1] * r[bb + 1] + data[k, 0, 2] * r[bb + 2]
            Ann = Ad[a, 0, 0]
            bs = b0 - ca * Ann
            xn = -bs / Ann if (bs < 0.0 and Ann > 0.0) else 0.0
            d0 = omega * (xn - ca - r[o])
            r[o] += d0
            dsum += d0 * d0
            stats[5] += 1
            continue
        b0 = q[o]
        b1 = q[o + 1]
        b2 = q[o + 2]
        for k in range(indptr[a], indptr[a + 1]):
            bb = 3 * indices[k]
            r0 = r[bb]
            r1 = r[bb + 1]
            r2 = r[bb + 2]
            b0 += data[k, 0, 0] * r0 + data[k, 0, 1] * r1 + data[k, 0, 2] * r2
            b1 += data[k, 1, 0] * r0 + data[k, 1, 1] * r1 + data[k, 1, 2] * r2
            b2 += data[k, 2, 0] * r0 + data[k, 2, 1] * r1 + data[k, 2, 2] * r2
        if ca != 0.0:
            b0 -= ca * Ad[a, 0, 0]
            b1 -= ca * Ad[a, 1, 0]
            b2 -= ca * Ad[a, 2, 0]
        x[0] = r[o] + ca
        x[1] = r[o + 1]
        x[2] = r[o + 2]
        _local_solve(Ad, Ainv, okinv, a, b0, b1, b2, mua, x, stats)
        d0 = omega * (x[0] - ca - r[o])
        d1 = omega * (x[1] - r[o + 1])
        d2 = omega * (x[2] - r[o + 2])
        r[o] += d0
        r[o + 1] += d1
        r[o + 2] += d2
        dsum += d0 * d0 + d1 * d1 + d2 * d2
    return dsum


@njit
def _nsgs_loop(indptr, indices, data, dblocks, has_diag, q, mu, c, has_c, sigma, r, u, omega, order,
               tol, max_sweeps, max_check, stall_sweeps, predict_sweeps, t0, time_limit, hist_t, hist_e, hist_s,
               rbest, stats):
    """Sweeps with checkpoints; returns (sweeps, n_hist, status, best_error)."""
    m = indptr.shape[0] - 1
    Ad = np.empty((m, 3, 3))
    Ainv = np.empty((m, 3, 3))
    okinv = np.empty(m, dtype=np.bool_)
    _prepare(dblocks, has_diag, sigma, Ad, Ainv, okinv)
    x = np.empty(3)
    nh = 0
    sweeps = 0
    status = _MAX_ITER
    next_check = 1
    last_err = -1.0
    last_check = 0
    best = np.inf
    best_at = 0
    halve_ref = np.inf
    halve_at = 0
    # initial error
    _velocity(indptr, indices, data, dblocks, q, r, u, sigma)
    err, errq = _errors(r, u, q, mu, c, has_c)
    hist_t[nh] = _now() - t0
    hist_e[nh] = err
    hist_s[nh] = 0
    nh += 1
    best = err
    rbest[:] = r
    halve_ref = err
    if err <= tol:
        return 0, nh, _CONVERGED, err, errq
    last_err = err
    while sweeps < max_sweeps:
        reverse = order == 1 or (order == 2 and (sweeps % 2 == 1))
        _sweep(indptr, indices, data, Ad, Ainv, okinv, q, mu, c, has_c, r, omega, reverse, x, stats)
        sweeps += 1
        if sweeps < next_check and sweeps < max_sweeps:
            continue
        _velocity(indptr, indices, data, dblocks, q, r, u, sigma)
        err, _ = _errors(r, u, q, mu, c, has_c)
        t = _now() - t0
        if nh < hist_t.shape[0]:
            hist_t[nh] = t
            hist_e[nh] = err
            hist_s[nh] = sweeps
            nh += 1
        if err < best:
            best = err
            best_at = sweeps
            rbest[:] = r
        if err <= tol:
            status = _CONVERGED
            break
        if time_limit > 0.0 and t >= time_limit:
            status = _TIME_LIMIT
            break
        if best <= 0.5 * halve_ref:
            halve_ref = best
            halve_at = sweeps
        elif sweeps - halve_at >= stall_sweeps:
            status = _STALLED
            break
        if predict_sweeps > 0 and sweeps >= 50:
            j = nh - 1
            while j > 0 and hist_s[j] > sweeps // 2:
                j -= 1
            if hist_s[j] < sweeps and hist_e[j] > 0.0 and err > 0.0:
                rate = (err / hist_e[j]) ** (1.0 / (sweeps - hist_s[j]))
                if rate >= 1.0 or math.log(tol / err) / math.log(rate) > predict_sweeps:
                    status = _STALLED
                    break
        # next checkpoint from the observed rate
        k = sweeps - last_check
        step = 1
        if last_err > 0.0 and err > 0.0 and err < last_err:
            rate = (err / last_err) ** (1.0 / k)
            if rate < 1.0:
                need = math.log(tol / err) / math.log(rate)
                step = int(0.5 * need)
        if step < 1:
            step = 1
        if step > max_check:
            step = max_check
        last_err = err
        last_check = sweeps
        next_check = sweeps + step
    if status != _CONVERGED and best < err:
        r[:] = rbest
        _velocity(indptr, indices, data, dblocks, q, r, u, sigma)
        err, errq = _errors(r, u, q, mu, c, has_c)
    else:
        err, errq = _errors(r, u, q, mu, c, has_c)
    return sweeps, nh, status, err, errq


_ORDERS = {"natural": 0, "reverse": 1, "symmetric": 2}


def _run(problem, *, tol, max_sweeps, r, opts, t0, time_limit, sigma=0.0, rk=None):
    indptr, indices, data, dblocks, has_diag = problem.split_blocks
    m = problem.m
    if not has_diag.all():
        a = int(np.flatnonzero(~has_diag)[0])
        from lcpgrain.problem import ProblemError
        raise ProblemError(f"{problem.source + ': ' if problem.source else ''}W has no diagonal block "
                           f"for contact {a}: the contact has no mass behind it")
    if opts.order not in _ORDERS:
        from lcpgrain.solvers import SolverOptionError
        raise SolverOptionError(f"option order must be one of {sorted(_ORDERS)}, got {opts.order!r}")
    if not 0.0 < opts.omega < 2.0:
        from lcpgrain.solvers import SolverOptionError
        raise SolverOptionError(f"option omega must be in (0, 2), got {opts.omega}")
    u = np.empty(3 * m)
    nh_max = min(max_sweeps, 4096) + 2
    ht = np.empty(nh_max)
    he = np.empty(nh_max)
    hs = np.empty(nh_max, dtype=np.int64)
    rbest = np.empty(3 * m)
    stats = np.zeros(6, dtype=np.int64)
    # the proximal subproblem: (W + sigma I) r + (q - sigma r_k)
    q = problem.q if rk is None else problem.q - sigma * rk
    sweeps, nh, status, err, errq = _nsgs_loop(
        indptr, indices, data, dblocks, has_diag, q, problem.mu, problem.c, problem.cohesion is not None,
        float(sigma), r, u, float(opts.omega), _ORDERS[opts.order], float(tol), int(max_sweeps),
        int(opts.max_check), int(opts.stall_sweeps), int(opts.predict_sweeps), float(t0),
        float(time_limit or 0.0), ht, he, hs, rbest, stats)
    local = dict(zip(("take_off", "stick", "slide_newton", "slide_bracket", "projection", "frictionless"),
                     stats.tolist()))
    return sweeps, list(zip(ht[:nh].tolist(), he[:nh].tolist())), _STATUS[status], local, u, (err, errq)


def solve_nsgs(problem, *, tol, max_iter, r0, time_limit, history, **options):
    """Block Gauss-Seidel with the exact local solve (method "nsgs").

    Parameters
    ----------
    problem : ContactProblem
    tol, max_iter, r0, time_limit, history
        See :func:`lcpgrain.solve`; ``max_iter`` counts sweeps (default 10000).
    **options
        See :class:`Options`.

    Returns
    -------
    SolveResult
        ``iterations`` = sweeps; ``info["updates"]`` = contact updates done.
    """
    opts = make_options(Options, "nsgs", options)
    t0 = time.perf_counter()
    r = np.zeros(3 * problem.m) if r0 is None else np.array(r0, dtype=np.float64)
    max_sweeps = 10000 if max_iter is None else int(max_iter)
    sweeps, hist, status, local, u, errors = _run(problem, tol=tol, max_sweeps=max_sweeps, r=r, opts=opts, t0=t0,
                                                  time_limit=time_limit)
    return finish(problem, r, tol=tol, iterations=sweeps, status=status, t0=t0,
                  history=hist if history else [], method="nsgs",
                  info={"updates": sweeps * problem.m, "local": local}, u=u, errors=errors)


def solve_prox(problem, *, tol, max_iter, r0, time_limit, history, **options):
    """Proximal point around NSGS (method "prox").

    Each outer step k solves, by NSGS warm-started at r_k, the problem
    u' = (W + sigma I) r + (q - sigma r_k) with the same law, then r_{k+1} = r.
    sigma starts at alpha mean(diag W) and adapts (see :class:`ProxOptions`).
    ``max_iter`` counts outer steps (default 500).
    """
    opts = make_options(ProxOptions, "prox", options)
    t0 = time.perf_counter()
    m = problem.m
    r = np.zeros(3 * m) if r0 is None else np.array(r0, dtype=np.float64)
    diagW = problem.W.diagonal()
    sigma = opts.alpha * float(np.mean(diagW[diagW > 0])) if (diagW > 0).any() else opts.alpha
    max_outer = 500 if max_iter is None else int(max_iter)
    from lcpgrain.residual import fc3d_error
    err = fc3d_error(problem, r)[0]
    hist = [(time.perf_counter() - t0, err)]
    status = "max_iter"
    sweeps_total = 0
    outer = 0
    inner_opts = Options(omega=opts.omega, max_check=opts.max_check, stall_sweeps=opts.stall_sweeps,
                         predict_sweeps=0,
                         order=opts.order)
    best_err, rbest = err, r.copy()
    while outer < max_outer:
        if err <= tol:
            status = "converged"
            break
        rk = r.copy()
        # the inner problem's own error is not the outer one; stop it on a fraction
        sub_tol = max(opts.inner_factor * err, 0.1 * tol)
        sw, _, inner_status, _, _, _ = _run(problem, tol=sub_tol, max_sweeps=opts.max_inner, r=r, opts=inner_opts, t0=t0,
                        time_limit=None, sigma=sigma, rk=rk)
        sweeps_total += sw
        outer += 1
        new = fc3d_error(problem, r)[0]
        hist.append((time.perf_counter() - t0, new))
        if new < best_err:
            best_err, rbest = new, r.copy()
        if inner_status == "converged" and new < err:
            sigma *= opts.shrink
        elif inner_status != "converged":
            sigma /= opts.shrink
        err = new
        if time_limit is not None and time.perf_counter() - t0 >= time_limit:
            status = "time_limit"
            break
    if err > tol:
        r = rbest
    return finish(problem, r, tol=tol, iterations=outer, status=status, t0=t0,
                  history=hist if history else [], method="prox",
                  info={"sweeps": sweeps_total, "sigma_final": sigma})
