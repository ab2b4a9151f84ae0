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
checkpoints chosen from the observed convergence rate: after the first sweep,
then at the sweep where the rate seen between the last two checks predicts tol
(twice the last interval when the error did not fall), at most ``max_check``
sweeps apart. A check (one product with W and the error) costs about one sweep,
so checking only where convergence is expected matters on short solves.

Implementation notes (what makes a contact update cost a few tens of ns):

* the whole sweep-and-check loop is one numba call; the local solve works on
  scalars only (no array in the per-contact path, branch counters in registers),
  and its rare branches (bracketing, projection) are a separate, non-inlined
  function. Kernels use ``error_model="numpy"``: a zero divisor gives inf/nan,
  which the tests that follow reject, instead of an exception;
* per contact, the diagonal block A = W_aa + sigma I and its inverse (for the
  stick test) sit in one contiguous row of 20 doubles;
* these rows, the block structure and the work arrays (history, best iterate)
  are built once per problem object and kept on it (in ``problem.__dict__``, as
  the problem's own cached ``split_blocks`` are), so a second call on the same
  problem allocates only r, u and the result. W is taken as immutable, as it
  already is by ``split_blocks``; q, mu and the cohesion are read at every call.
  A call takes the work arrays off the problem while it runs: a concurrent call
  on the same problem builds its own;
* the kernel takes its options as two small arrays (kept per set of options) and
  its work arrays as one float and one int buffer: a call from Python costs about
  0.1 us per array argument;
* the clock read at checkpoints is ``clock_gettime(CLOCK_MONOTONIC)`` called from
  the compiled code (the clock of :func:`time.perf_counter` on Linux; an
  object-mode callback elsewhere), and from r = 0 the initial velocity is q
  (no product with W).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numba
import numpy as np

from lcpgrain._fixed import _log, _sincos
from lcpgrain._numba import njit
from lcpgrain.laws import _proj_cone
from lcpgrain.residual import _errors
from lcpgrain.solvers import finish, make_options

__all__ = ["Options", "ProxOptions", "solve_nsgs", "solve_prox"]

# status codes of the kernel
_CONVERGED, _MAX_ITER, _TIME_LIMIT, _STALLED = 0, 1, 2, 3
_STATUS = ("converged", "max_iter", "time_limit", "stalled")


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
    remedy_omega : float
        Stall remedy: when one of the two tests above fires for the first time, NSGS
        does not stop but restarts from its best iterate with relaxation
        ``remedy_omega`` and alternating sweep directions; it stops ("stalled") only
        if that does not halve the error within ``remedy_sweeps`` sweeps (and then
        by the same tests). 0 disables the remedy. The exact local solve can make the
        plain sweep cycle on a rank-deficient W (NOTES.md); measured, from the
        stalled iterate: 1-4 sweeps to 1e-8 on cohesive resting-grain steps that
        cycled at 1.07e-8, 37 sweeps instead of about 430 to 1e-4 on
        spheres-in-a-box.
    remedy_sweeps : int
        Sweeps the remedy gets to halve the error (and its stagnation window).
    anderson : int
        Anderson acceleration of the sweep's fixed point (0: off): the memory, the
        number of past residual differences kept. NSGS is a fixed-point iteration
        r <- G(r), G = ``anderson_every`` sweeps; after each application the
        iterate becomes G(x) - dG gamma, gamma the least-squares fit of the last
        ``anderson`` differences of the residuals f = G(x) - x (dF) to f, projected
        on the cones. Safeguard: the differences are dropped (restart; the iterate
        stays G(x)) whenever ||f|| grew since the previous application. The stall
        remedy, if it starts, sweeps without it. On jammed packings of rigid grains
        the plain sweep converges at a slow linear rate and this extrapolation cuts
        the sweeps 4-12x, 2-4x on the hardest steps, for 5-20 % more time per sweep
        at memory 5 (700-770 contacts; figures in :mod:`lcpgrain.solvers.auto`, command
        ``python benchmarks/jammed.py``). The iterate it returns differs from the
        plain sweep's where r is not unique (hyperstatic contacts), and the restart
        test can branch on rounding-level changes of the problem.
    anderson_every : int
        Sweeps per fixed-point application (>= 1).
    body_form : bool
        Sweep in the body form (:class:`lcpgrain.problem.BodyForm`: b_a = q_a + G_a v,
        then v += M^-1 G_a^T dr, O(1) per contact) when the problem carries W's factors
        (the engine's problems and the condensed ones do), instead of W's explicit
        rows (O(row length): a loaded plate's contacts each carry a block per other
        plate contact). The same Gauss-Seidel iteration, rounded differently; its
        diagonal blocks come from the factors too. Measured in
        ``benchmarks/body_form.py``.
    """

    omega: float = 1.0
    max_check: int = 25
    stall_sweeps: int = 2000
    predict_sweeps: int = 0
    order: str = "natural"
    remedy_omega: float = 0.8
    remedy_sweeps: int = 100
    anderson: int = 0
    anderson_every: int = 1
    body_form: bool = True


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


# ----------------------------------------------------------------------------- clock

def _clock_intrinsic():
    """``_clock_ns()``: CLOCK_MONOTONIC in ns from compiled code (Linux), or None."""
    if not sys.platform.startswith("linux") or \
            time.get_clock_info("perf_counter").implementation != "clock_gettime(CLOCK_MONOTONIC)":
        return None
    try:
        from llvmlite import ir
        from numba.core import cgutils
        from numba.extending import intrinsic
    except ImportError:  # pragma: no cover
        return None

    @intrinsic
    def _clock_ns(typingctx):
        def codegen(context, builder, signature, args):
            i32 = ir.IntType(32)
            i64 = ir.IntType(64)
            ts_t = ir.LiteralStructType([i64, i64])
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i32, [i32, ts_t.as_pointer()]),
                                                "clock_gettime")
            ts = cgutils.alloca_once(builder, ts_t)
            builder.call(fn, [ir.Constant(i32, 1), ts])  # CLOCK_MONOTONIC = 1 on Linux
            zero = ir.Constant(i32, 0)
            sec = builder.load(builder.gep(ts, [zero, zero]))
            nsec = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
            return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

        return numba.types.int64(), codegen

    return _clock_ns


_clock_ns = _clock_intrinsic()

if _clock_ns is not None:
    @njit
    def _now():
        """time.perf_counter() from compiled code, without an object-mode call."""
        return _clock_ns() * 1e-9
else:  # pragma: no cover - other platforms: an object-mode callback (about 1 us)
    @njit
    def _now():
        with numba.objmode(t="float64"):
            t = time.perf_counter()
        return t


# ----------------------------------------------------------------------------- per-contact rows

#: per-contact row: A = W_aa + sigma I (9, row-major) | A^-1 (9) | 1.0 if A^-1 exists | pad
_NP = 20
_OK = 18


@njit(error_model="numpy")
def _prepare(dblocks, has_diag, sigma, P):
    """Fill the per-contact rows P (m, _NP) for the regularisation sigma."""
    m = dblocks.shape[0]
    for a in range(m):
        for i in range(3):
            for j in range(3):
                P[a, 3 * i + j] = dblocks[a, i, j]
            P[a, 4 * i] += sigma
        A00, A01, A02 = P[a, 0], P[a, 1], P[a, 2]
        A10, A11, A12 = P[a, 3], P[a, 4], P[a, 5]
        A20, A21, A22 = P[a, 6], P[a, 7], P[a, 8]
        c00 = A11 * A22 - A12 * A21
        c01 = A12 * A20 - A10 * A22
        c02 = A10 * A21 - A11 * A20
        det = A00 * c00 + A01 * c01 + A02 * c02
        scale = abs(A00) + abs(A11) + abs(A22)
        ok = has_diag[a] and not (scale == 0.0 or abs(det) <= 1e-14 * scale * scale * scale)
        for k in range(9, _NP):
            P[a, k] = 0.0
        if ok:  # Cramer's rule
            inv = 1.0 / det
            P[a, 9] = c00 * inv
            P[a, 12] = c01 * inv
            P[a, 15] = c02 * inv
            P[a, 10] = (A02 * A21 - A01 * A22) * inv
            P[a, 13] = (A00 * A22 - A02 * A20) * inv
            P[a, 16] = (A01 * A20 - A00 * A21) * inv
            P[a, 11] = (A01 * A12 - A02 * A11) * inv
            P[a, 14] = (A02 * A10 - A00 * A12) * inv
            P[a, 17] = (A00 * A11 - A01 * A10) * inv
            P[a, _OK] = 1.0


# ----------------------------------------------------------------------------- local solve

@njit(inline="always", error_model="numpy")
def _slide_eval(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, c, s):
    """Sliding branch at direction d = (c, s): D, r_n, g = u_t x d, dg/dtheta, lambda."""
    D = A00 + mu * (A01 * c + A02 * s)
    rn = -b0 / D
    A1 = A10 + mu * (A11 * c + A12 * s)
    A2 = A20 + mu * (A21 * c + A22 * s)
    ut1 = rn * A1 + b1
    ut2 = rn * A2 + b2
    g = -ut1 * s + ut2 * c
    dD = mu * (-A01 * s + A02 * c)
    drn = b0 * dD / (D * D)
    dA1 = mu * (-A11 * s + A12 * c)
    dA2 = mu * (-A21 * s + A22 * c)
    dut1 = drn * A1 + rn * dA1
    dut2 = drn * A2 + rn * dA2
    lam = -(ut1 * c + ut2 * s)
    dg = -dut1 * s + dut2 * c + lam
    return D, rn, g, dg, lam


@njit(error_model="numpy")
def _slide_fallback(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, x0, x1, x2):
    """When the Newton on the angle fails: bracket g on a ring of angles and bisect
    where lambda >= 0, else De Saxcé's projection. Returns (x0, x1, x2, branch)."""
    scale = abs(b0) + abs(b1) + abs(b2)
    nring = 48
    prev_th = 0.0
    prev_g = 0.0
    prev_valid = False
    for k in range(nring + 1):
        t = -math.pi + 2.0 * math.pi * k / nring
        st, ct = _sincos(t)
        D, rn, g, dg, lam = _slide_eval(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, ct, st)
        valid = D > 0.0 and lam >= 0.0
        if valid and prev_valid and g * prev_g <= 0.0:
            lo = prev_th
            hi = t
            glo = prev_g
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                sm, cm = _sincos(mid)
                D, rn, gm, dg, lam = _slide_eval(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, cm, sm)
                if gm * glo <= 0.0:
                    hi = mid
                else:
                    lo = mid
                    glo = gm
            th = 0.5 * (lo + hi)
            s, c = _sincos(th)
            D, rn, g, dg, lam = _slide_eval(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, c, s)
            if D > 0.0 and rn >= 0.0 and lam >= -1e-12 * scale:
                return rn, mu * rn * c, mu * rn * s, 3
        prev_th = t
        prev_g = g
        prev_valid = valid
    # De Saxcé's fixed point x <- P_K(x - rho u_hat), rho from A
    rho = 1.0 / (abs(A00) + abs(A11) + abs(A22))
    for _ in range(500):
        u0 = A00 * x0 + A01 * x1 + A02 * x2 + b0
        u1 = A10 * x0 + A11 * x1 + A12 * x2 + b1
        u2 = A20 * x0 + A21 * x1 + A22 * x2 + b2
        un = u0 + mu * math.sqrt(u1 * u1 + u2 * u2)
        y0, y1, y2 = _proj_cone(x0 - rho * un, x1 - rho * u1, x2 - rho * u2, mu)
        dx = abs(y0 - x0) + abs(y1 - x1) + abs(y2 - x2)
        x0, x1, x2 = y0, y1, y2
        if dx <= 1e-15 * (abs(x0) + abs(x1) + abs(x2)):
            break
    return x0, x1, x2, 4


@njit(inline="always", error_model="numpy")
def _local_solve(P, a, b0, b1, b2, mu, x0, x1, x2):
    """Exact solution of the 3x3 Coulomb problem u = A_a x + b; (x0, x1, x2) is the
    warm start. Returns (x0, x1, x2, branch): 0 take-off, 1 stick, 2 slide (Newton),
    3 slide (bracketing), 4 projection fallback."""
    if b0 >= 0.0:  # take-off
        return 0.0, 0.0, 0.0, 0
    # initial sliding direction: the previous reaction's if it was sliding, else the stick one's
    c = x1
    s = x2
    nprev = math.sqrt(c * c + s * s)
    prev_slides = nprev > 0.0 and nprev >= mu * x0 * (1.0 - 1e-9)
    if P[a, _OK] != 0.0:  # stick
        s0 = -(P[a, 9] * b0 + P[a, 10] * b1 + P[a, 11] * b2)
        s1 = -(P[a, 12] * b0 + P[a, 13] * b1 + P[a, 14] * b2)
        s2 = -(P[a, 15] * b0 + P[a, 16] * b1 + P[a, 17] * b2)
        nt = math.sqrt(s1 * s1 + s2 * s2)
        if s0 >= 0.0 and nt <= mu * s0:
            return s0, s1, s2, 1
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
    A00 = P[a, 0]
    A01 = P[a, 1]
    A02 = P[a, 2]
    A10 = P[a, 3]
    A11 = P[a, 4]
    A12 = P[a, 5]
    A20 = P[a, 6]
    A21 = P[a, 7]
    A22 = P[a, 8]
    # slide: scalar Newton on the angle of d = (c, s); the step rotates d by atan(step)
    scale = abs(b0) + abs(b1) + abs(b2)
    for _ in range(30):
        D, rn, g, dg, lam = _slide_eval(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, c, s)
        if D <= 0.0:
            break
        if abs(g) <= 1e-13 * scale:
            if lam >= -1e-13 * scale and rn >= 0.0:
                return rn, mu * rn * c, mu * rn * s, 2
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
    return _slide_fallback(A00, A01, A02, A10, A11, A12, A20, A21, A22, b0, b1, b2, mu, x0, x1, x2)


# ----------------------------------------------------------------------------- sweep and loop

@njit(error_model="numpy")
def _velocity(indptr, indices, data, P, q, r, u):
    """u = (W + sigma I) r + q: off-diagonal block-CSR plus the rows' A = W_aa + sigma I."""
    m = indptr.shape[0] - 1
    for a in range(m):
        o = 3 * a
        r0 = r[o]
        r1 = r[o + 1]
        r2 = r[o + 2]
        u0 = q[o] + P[a, 0] * r0 + P[a, 1] * r1 + P[a, 2] * r2
        u1 = q[o + 1] + P[a, 3] * r0 + P[a, 4] * r1 + P[a, 5] * r2
        u2 = q[o + 2] + P[a, 6] * r0 + P[a, 7] * r1 + P[a, 8] * r2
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


@njit(inline="always", error_model="numpy")
def _row(P, a, b0, b1, b2, mua, ca, r, omega, relax):
    """The new reaction of contact a, from b = q_a + sum_{b != a} W_ab r_b (u_a = A_a r_a + b).

    Writes r[3a:3a+3] (relaxed by omega when ``relax``); returns the branch of the
    local solve (0-4, :func:`_local_solve`), 5 for a frictionless contact (normal
    row only: b1, b2 are not read)."""
    o = 3 * a
    if mua == 0.0:
        # 1-D LCP on the normal row only: no tangential work at all
        Ann = P[a, 0]
        bs = b0 - ca * Ann
        xn = -bs / Ann if (bs < 0.0 and Ann > 0.0) else 0.0
        if relax:
            r[o] += omega * (xn - ca - r[o])
        else:
            r[o] = xn - ca
        return 5
    x0 = r[o]
    x1 = r[o + 1]
    x2 = r[o + 2]
    if ca != 0.0:
        b0 -= ca * P[a, 0]
        b1 -= ca * P[a, 3]
        b2 -= ca * P[a, 6]
        x0 += ca
    y0, y1, y2, kind = _local_solve(P, a, b0, b1, b2, mua, x0, x1, x2)
    if relax:
        r[o] += omega * (y0 - ca - r[o])
        r[o + 1] += omega * (y1 - r[o + 1])
        r[o + 2] += omega * (y2 - r[o + 2])
    else:
        r[o] = y0 - ca
        r[o + 1] = y1
        r[o + 2] = y2
    return kind


@njit(error_model="numpy")
def _sweep(indptr, indices, data, P, q, mu, c, r, omega, reverse, stats):
    """One Gauss-Seidel sweep over the contacts (W's explicit rows); adds the branch counts to stats."""
    m = indptr.shape[0] - 1
    relax = omega != 1.0
    for ii in range(m):
        a = m - 1 - ii if reverse else ii
        o = 3 * a
        k0 = indptr[a]
        k1 = indptr[a + 1]
        b0 = q[o]
        if mu[a] == 0.0:
            for k in range(k0, k1):
                bb = 3 * indices[k]
                b0 += data[k, 0, 0] * r[bb] + data[k, 0, 1] * r[bb + 1] + data[k, 0, 2] * r[bb + 2]
            stats[_row(P, a, b0, 0.0, 0.0, 0.0, c[a], r, omega, relax)] += 1
            continue
        b1 = q[o + 1]
        b2 = q[o + 2]
        for k in range(k0, k1):
            bb = 3 * indices[k]
            r0 = r[bb]
            r1 = r[bb + 1]
            r2 = r[bb + 2]
            b0 += data[k, 0, 0] * r0 + data[k, 0, 1] * r1 + data[k, 0, 2] * r2
            b1 += data[k, 1, 0] * r0 + data[k, 1, 1] * r1 + data[k, 1, 2] * r2
            b2 += data[k, 2, 0] * r0 + data[k, 2, 1] * r1 + data[k, 2, 2] * r2
        stats[_row(P, a, b0, b1, b2, mu[a], c[a], r, omega, relax)] += 1


@njit(inline="always", error_model="numpy")
def _add_gv(node, G, v, a, b0, b1, b2):
    """(b0, b1, b2) + G_a v: contact a's relative velocity from the node velocities v."""
    for s in range(2):
        k = node[a, s]
        if k < 0:
            continue
        p = 6 * k
        for j in range(6):
            vj = v[p + j]
            b0 += G[a, s, 0, j] * vj
            b1 += G[a, s, 1, j] * vj
            b2 += G[a, s, 2, j] * vj
    return b0, b1, b2


@njit(inline="always", error_model="numpy")
def _add_xr(node, X, v, a, d0, d1, d2):
    """v += X_a^T d: the node velocities an impulse d at contact a adds."""
    for s in range(2):
        k = node[a, s]
        if k < 0:
            continue
        p = 6 * k
        for j in range(6):
            v[p + j] += X[a, s, 0, j] * d0 + X[a, s, 1, j] * d1 + X[a, s, 2, j] * d2


@njit(error_model="numpy")
def _body_sync(node, X, r, v):
    """v = M^-1 J^T r, node by node (6 entries each): the velocities the reactions r give."""
    v[:] = 0.0
    for a in range(node.shape[0]):
        _add_xr(node, X, v, a, r[3 * a], r[3 * a + 1], r[3 * a + 2])


@njit(error_model="numpy")
def _velocity_body(node, G, q, v, u):
    """u = q + J v (= W r + q for v = M^-1 J^T r), in the body form."""
    for a in range(node.shape[0]):
        o = 3 * a
        u[o], u[o + 1], u[o + 2] = _add_gv(node, G, v, a, q[o], q[o + 1], q[o + 2])


@njit(error_model="numpy")
def _sweep_body(node, G, X, D, P, q, mu, c, r, v, omega, reverse, stats):
    """One Gauss-Seidel sweep in the body form: b_a = q_a + G_a v - W_aa r_a, then
    v += X_a (r_a,new - r_a) (v = M^-1 J^T r on entry and on exit, to rounding)."""
    m = node.shape[0]
    relax = omega != 1.0
    for ii in range(m):
        a = m - 1 - ii if reverse else ii
        o = 3 * a
        r0 = r[o]
        r1 = r[o + 1]
        r2 = r[o + 2]
        b0, b1, b2 = _add_gv(node, G, v, a, q[o] - (D[a, 0, 0] * r0 + D[a, 0, 1] * r1 + D[a, 0, 2] * r2),
                             q[o + 1] - (D[a, 1, 0] * r0 + D[a, 1, 1] * r1 + D[a, 1, 2] * r2),
                             q[o + 2] - (D[a, 2, 0] * r0 + D[a, 2, 1] * r1 + D[a, 2, 2] * r2))
        stats[_row(P, a, b0, b1, b2, mu[a], c[a], r, omega, relax)] += 1
        d0 = r[o] - r0
        d1 = r[o + 1] - r1
        d2 = r[o + 2] - r2
        if d0 != 0.0 or d1 != 0.0 or d2 != 0.0:
            _add_xr(node, X, v, a, d0, d1, d2)


@njit(error_model="numpy")
def _anderson(r, mu, c, xa, gp, fp, dF, dG, gram, gam, aa):
    """One Anderson step at the end of a map application (see :class:`Options`).

    On entry r = G(xa), the result of ``anderson_every`` sweeps from xa. aa holds
    (columns in use, next slot, previous residual norm, 1 if gp/fp hold the
    previous pair). Keeps the last len(dF) differences of the residuals f = G(x) - x
    (dF) and of the images (dG), and their Gram matrix; r <- G(x) - dG gamma with
    gamma = argmin ||f - dF gamma|| (Tikhonov 1e-10 trace), projected per contact
    on its cone (shifted by the cohesion). Restarts (drops the differences, r stays
    G(x)) when ||f|| grew since the previous application or the small system is
    singular. Returns 1 if r was extrapolated, 0 if not, -1 on a restart."""
    n = r.shape[0]
    mem = dF.shape[0]
    fn2 = 0.0
    for i in range(n):
        f = r[i] - xa[i]
        fn2 += f * f
    fn = math.sqrt(fn2)
    na = int(aa[0])
    slot = int(aa[1])
    restarted = False
    if aa[3] != 0.0 and fn > aa[2]:
        na = 0
        slot = 0
        restarted = True
    elif aa[3] != 0.0:
        # new difference column at ``slot``
        for i in range(n):
            f = r[i] - xa[i]
            dF[slot, i] = f - fp[i]
            dG[slot, i] = r[i] - gp[i]
        if na < mem:
            na += 1
        for j in range(na):
            acc = 0.0
            for i in range(n):
                acc += dF[slot, i] * dF[j, i]
            gram[slot, j] = acc
            gram[j, slot] = acc
        slot = (slot + 1) % mem
    aa[2] = fn
    aa[3] = 1.0
    for i in range(n):
        gp[i] = r[i]
        fp[i] = r[i] - xa[i]
    aa[0] = na
    aa[1] = slot
    if restarted:
        return -1
    if na == 0:
        return 0
    # normal equations (gram + reg I) gamma = dF^T f, Gaussian elimination with partial pivoting
    k = na
    A = np.empty((k, k + 1))
    tr = 0.0
    for j in range(k):
        tr += gram[j, j]
    reg = 1e-10 * tr
    for j in range(k):
        for l in range(k):
            A[j, l] = gram[j, l]
        A[j, j] += reg
        acc = 0.0
        for i in range(n):
            acc += dF[j, i] * fp[i]
        A[j, k] = acc
    for col in range(k):
        piv = col
        big = abs(A[col, col])
        for row in range(col + 1, k):
            if abs(A[row, col]) > big:
                big = abs(A[row, col])
                piv = row
        if not big > 1e-300:
            aa[0] = 0
            aa[1] = 0
            return -1
        if piv != col:
            for l in range(k + 1):
                t = A[col, l]
                A[col, l] = A[piv, l]
                A[piv, l] = t
        for row in range(col + 1, k):
            fac = A[row, col] / A[col, col]
            for l in range(col, k + 1):
                A[row, l] -= fac * A[col, l]
    for col in range(k - 1, -1, -1):
        acc = A[col, k]
        for l in range(col + 1, k):
            acc -= A[col, l] * gam[l]
        gam[col] = acc / A[col, col]
    for j in range(k):
        gj = gam[j]
        for i in range(n):
            r[i] -= gj * dG[j, i]
    m = mu.shape[0]
    for a in range(m):
        o = 3 * a
        ca = c[a]
        y0, y1, y2 = _proj_cone(r[o] + ca, r[o + 1], r[o + 2], mu[a])
        r[o] = y0 - ca
        r[o + 1] = y1
        r[o + 2] = y2
    return 1


@njit(error_model="numpy")
def _nsgs_loop(indptr, indices, data, P, q, mu, c, has_c, r, u, r_zero, tol, max_sweeps, t0, time_limit,
               kf, ki, fw, iw, body, node, G, X, D):
    """Sweeps with checkpoints; returns (sweeps, n_hist, status, error, error_q).

    On return, u = (W + sigma I) r + q for the returned r (the best iterate met
    when not converged). ``r_zero``: r is 0 on entry, hence u = q.

    The arguments are packed (a call from Python costs about 0.1 us per array
    argument): ``kf`` = (omega, remedy_omega) and ``ki`` = (order, max_check,
    stall_sweeps, predict_sweeps, remedy_sweeps, Anderson memory, anderson_every), the
    options (:func:`_check`); ``fw`` holds the float work arrays one after the other
    (history times ht and errors he, the best iterate, the Anderson arrays, the
    body-form node velocities v; :meth:`_Work.buffers`), ``iw`` the history sweeps hs
    and the counts ``stats``: stats[6] is the sweep where the stall remedy started
    (-1: not used), stats[7], stats[8] count the Anderson extrapolations and
    restarts. With a memory > 0, an Anderson step (:func:`_anderson`) follows every
    ``anderson_every`` sweeps until the stall remedy starts (the remedy's sweeps are
    plain).
    """
    omega = kf[0]
    remedy_omega = kf[1]
    order = ki[0]
    max_check = ki[1]
    stall_sweeps = ki[2]
    predict_sweeps = ki[3]
    remedy_sweeps = ki[4]
    mem = ki[5]
    aa_every = ki[6] if mem > 0 else 0
    m3 = r.shape[0]
    n = m3 if mem > 0 else 1
    km = mem if mem > 0 else 1
    ht = fw[0:_NH]
    he = fw[_NH:2 * _NH]
    o = 2 * _NH
    rbest = fw[o:o + m3]
    o += m3
    xa = fw[o:o + n]
    o += n
    gp = fw[o:o + n]
    o += n
    fp = fw[o:o + n]
    o += n
    dF = fw[o:o + km * n].reshape((km, n))
    o += km * n
    dG = fw[o:o + km * n].reshape((km, n))
    o += km * n
    gram = fw[o:o + km * km].reshape((km, km))
    o += km * km
    gam = fw[o:o + km]
    o += km
    aa = fw[o:o + 4]
    o += 4
    v = fw[o:]
    hs = iw[0:_NH]
    stats = iw[_NH:_NH + 9]
    for i in range(stats.shape[0]):
        stats[i] = 0
    stats[6] = -1
    aa_on = aa_every > 0
    aa_count = 0
    for i in range(aa.shape[0]):
        aa[i] = 0.0
    remedy_at = -1
    p0 = 0      # sweep and history row from which the rate prediction is made
    h0 = 0
    nh_max = ht.shape[0]
    nh = 0
    sweeps = 0
    status = _MAX_ITER
    next_check = 1
    last_check = 0
    best_at = 0
    halve_at = 0
    # initial error
    if r_zero:
        u[:] = q
        if body:
            v[:] = 0.0
    elif body:
        _body_sync(node, X, r, v)
        _velocity_body(node, G, q, v, u)
    else:
        _velocity(indptr, indices, data, P, q, r, u)
    dirty = False   # body form: r changed outside a sweep, v is stale
    err, errq = _errors(r, u, q, mu, c, has_c)
    ht[0] = _now() - t0
    he[0] = err
    hs[0] = 0
    nh = 1
    if err <= tol:
        return 0, nh, _CONVERGED, err, errq
    best = err
    best_at = 0
    rbest[:] = r
    halve_ref = err
    last_err = err
    while sweeps < max_sweeps:
        if aa_on and aa_count == 0:
            xa[:] = r
        reverse = order == 1 or (order == 2 and (sweeps % 2 == 1))
        if body:
            if dirty:
                _body_sync(node, X, r, v)
                dirty = False
            _sweep_body(node, G, X, D, P, q, mu, c, r, v, omega, reverse, stats)
        else:
            _sweep(indptr, indices, data, P, q, mu, c, r, omega, reverse, stats)
        sweeps += 1
        if aa_on:
            aa_count += 1
            if aa_count == aa_every:
                aa_count = 0
                kind = _anderson(r, mu, c, xa, gp, fp, dF, dG, gram, gam, aa)
                if kind > 0:
                    dirty = True
                    stats[7] += 1
                elif kind < 0:
                    stats[8] += 1
        if sweeps < next_check and sweeps < max_sweeps:
            continue
        if body:  # v afresh from r: no rounding drift of the sweeps' updates reaches the error
            _body_sync(node, X, r, v)
            dirty = False
            _velocity_body(node, G, q, v, u)
        else:
            _velocity(indptr, indices, data, P, q, r, u)
        err, errq = _errors(r, u, q, mu, c, has_c)
        t = _now() - t0
        if nh < nh_max:
            ht[nh] = t
            he[nh] = err
            hs[nh] = sweeps
            nh += 1
        if err < best:
            best = err
            best_at = sweeps
            rbest[:] = r
        if err <= tol:
            return sweeps, nh, _CONVERGED, err, errq
        if time_limit > 0.0 and t >= time_limit:
            status = _TIME_LIMIT
            break
        stalled = False
        if best <= 0.5 * halve_ref:
            halve_ref = best
            halve_at = sweeps
        elif sweeps - halve_at >= (stall_sweeps if remedy_at < 0 else remedy_sweeps):
            stalled = True
        if not stalled and predict_sweeps > 0 and sweeps - p0 >= 50:
            # the rate over the second half of the sweeps (since the remedy, if any)
            mid = p0 + (sweeps - p0) // 2
            j = nh - 1
            while j > h0 and hs[j] > mid:
                j -= 1
            if hs[j] < sweeps and he[j] > 0.0 and err > 0.0:
                # rate = (err / he[j])^(1 / (sweeps - hs[j])), compared through its logarithm
                lr = _log(err / he[j]) / (sweeps - hs[j])
                if lr >= 0.0 or _log(tol / err) / lr > predict_sweeps:
                    stalled = True
        if stalled:
            if remedy_omega <= 0.0 or remedy_at >= 0:
                status = _STALLED
                break
            # stall remedy: from the best iterate, relaxed sweeps in alternating directions;
            # it gets remedy_sweeps sweeps to halve the error (see Options)
            remedy_at = sweeps
            stats[6] = sweeps
            aa_on = False
            omega = remedy_omega
            order = 2
            r[:] = rbest
            dirty = True
            halve_ref = best
            halve_at = sweeps
            p0 = sweeps
            h0 = nh - 1
            last_err = best
            last_check = sweeps
            next_check = sweeps + 1
            continue
        # next checkpoint: where the rate seen since the last one predicts tol (a check
        # costs about one sweep, measured: 0.6-1.3); twice the last interval if the error
        # did not fall
        k = sweeps - last_check
        step = 2 * k
        if last_err > 0.0 and err > 0.0 and err / last_err < 1.0:
            # sweeps to tol at the rate (err / last_err)^(1 / k): k log(tol / err) / log(err / last_err)
            est = k * (_log(tol / err) / _log(err / last_err))
            step = int(est) if est < max_check else max_check
        if step < 1:
            step = 1
        if step > max_check:
            step = max_check
        last_err = err
        last_check = sweeps
        next_check = sweeps + step
    if best < err:
        r[:] = rbest
        if body:
            _body_sync(node, X, r, v)
            _velocity_body(node, G, q, v, u)
        else:
            _velocity(indptr, indices, data, P, q, r, u)
        err, errq = _errors(r, u, q, mu, c, has_c)
    return sweeps, nh, status, err, errq


# ----------------------------------------------------------------------------- Python side

_ORDERS = {"natural": 0, "reverse": 1, "symmetric": 2}
_WORK_KEY = "_lcpgrain_nsgs_work"
_NH = 4098   # history rows kept by the kernel (the checkpoints after the 4097th are not recorded)


#: the body-form arrays of a problem without a body form (empty; the kernel does not read them)
_NO_BODY = (np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2, 3, 6)), np.zeros((0, 2, 3, 6)), np.zeros((0, 3, 3)))


class _Work:
    """What NSGS needs of a problem besides q and r, built once per problem object."""

    __slots__ = ("indptr", "indices", "data", "dblocks", "has_diag", "zeros", "P", "sigma_P", "sigma", "iw",
                 "hs", "stats", "fws", "body", "nv")

    def __init__(self, problem):
        indptr, indices, data, dblocks, has_diag = problem.split_blocks
        if not has_diag.all():
            a = int(np.flatnonzero(~has_diag)[0])
            from lcpgrain.problem import ProblemError
            raise ProblemError(f"{problem.source + ': ' if problem.source else ''}W has no diagonal block "
                               f"for contact {a}: the contact has no mass behind it")
        m = problem.m
        self.indptr, self.indices, self.data, self.dblocks, self.has_diag = indptr, indices, data, dblocks, has_diag
        self.zeros = np.zeros(m)    # c when the problem has no cohesion
        self.P = np.empty((m, _NP))
        _prepare(dblocks, has_diag, 0.0, self.P)
        self.sigma_P = None
        self.sigma = None
        self.iw = np.zeros(_NH + 9, dtype=np.int64)
        self.hs = self.iw[:_NH]
        self.stats = self.iw[_NH:]
        self.fws = {}
        bf = problem.body_form
        if bf is None:
            self.body = (False, *_NO_BODY, self.P)
            self.nv = 0
        else:
            D = bf.diagonal()
            PB = np.empty((m, _NP))
            _prepare(D, has_diag, 0.0, PB)
            self.body = (True, bf.node, bf.G, bf.X, D, PB)
            self.nv = 6 * bf.n_nodes

    def buffers(self, mem):
        """The float work buffer of :func:`_nsgs_loop` for Anderson memory ``mem`` (kept for the
        last two memories used: ``auto`` and ``nsgs`` calls on one problem alternate)."""
        fw = self.fws.get(mem)
        if fw is None:
            m3 = 3 * (self.indptr.shape[0] - 1)
            n = m3 if mem else 1
            k = max(mem, 1)
            fw = np.zeros(2 * _NH + m3 + 3 * n + 2 * k * n + k * k + k + 4 + self.nv)
            if len(self.fws) >= 2:
                del self.fws[next(iter(self.fws))]
            self.fws[mem] = fw
        return fw

    def __reduce__(self):
        # work arrays are not part of a problem's state: a pickled or deep-copied
        # problem comes back without them (they are rebuilt on first use)
        return (_no_work, ())

    def rows(self, sigma):
        """The per-contact rows for the regularisation sigma (the last sigma's are kept)."""
        if sigma == 0.0:
            return self.P
        if self.sigma != sigma:
            if self.sigma_P is None:
                self.sigma_P = np.empty_like(self.P)
            _prepare(self.dblocks, self.has_diag, sigma, self.sigma_P)
            self.sigma = sigma
        return self.sigma_P


def _no_work():
    return None


def _check(opts):
    """Validate the options; returns the kernel's option arrays (:func:`_nsgs_loop`'s ``kf``
    and ``ki``), the Anderson memory and ``body_form``."""
    if opts.order not in _ORDERS:
        from lcpgrain.solvers import SolverOptionError
        raise SolverOptionError(f"option order must be one of {sorted(_ORDERS)}, got {opts.order!r}")
    if not 0.0 < opts.omega < 2.0:
        from lcpgrain.solvers import SolverOptionError
        raise SolverOptionError(f"option omega must be in (0, 2), got {opts.omega}")
    if not 0.0 <= opts.remedy_omega < 2.0:
        from lcpgrain.solvers import SolverOptionError
        raise SolverOptionError(f"option remedy_omega must be 0 (off) or in (0, 2), got {opts.remedy_omega}")
    for name, lo, hi in (("anderson", 0, 100), ("anderson_every", 1, 10 ** 6)):
        v = getattr(opts, name)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
            from lcpgrain.solvers import SolverOptionError
            raise SolverOptionError(f"option {name} must be an int in [{lo}, {hi}], got {v!r}")
    kf = np.array([float(opts.omega), float(opts.remedy_omega)])
    ki = np.array([_ORDERS[opts.order], int(opts.max_check), int(opts.stall_sweeps), int(opts.predict_sweeps),
                   int(opts.remedy_sweeps), int(opts.anderson), int(opts.anderson_every)], dtype=np.int64)
    return kf, ki, int(opts.anderson), bool(opts.body_form)


_DEFAULTS = _check(Options())
_PARAMS: dict = {}   # options (items and value types) -> _check(...), so repeated calls (auto) skip the dataclass


def _params(options):
    """The kernel parameters for the keyword options of a call (validated, cached)."""
    if not options:
        return _DEFAULTS
    try:
        # the value's type is part of the key: 1 == True would otherwise reuse body_form=True's check
        key = (tuple(options.items()), tuple(map(type, options.values())))
        params = _PARAMS.get(key)
    except TypeError:   # an unhashable value: validate it the long way (it raises)
        return _check(make_options(Options, "nsgs", options))
    if params is None:
        params = _check(make_options(Options, "nsgs", options))
        if len(_PARAMS) >= 256:
            _PARAMS.clear()
        _PARAMS[key] = params
    return params


def _run(problem, *, tol, max_sweeps, r, params, t0, time_limit, sigma=0.0, rk=None, r_zero=False,
         history=True):
    """One kernel call: (sweeps, history, status, local counts, u, (error, error_q), remedy sweep,
    Anderson counts or None); r in/out.

    ``params`` = :func:`_check` of the options.
    """
    cache = problem.__dict__
    ws = cache.pop(_WORK_KEY, None)     # taken off the problem while in use (re-entrancy)
    if ws is None:
        ws = _Work(problem)
    u = np.empty(r.shape[0])
    kf, ki, mem, bf = params
    c = problem.cohesion
    has_c = c is not None
    body, node, G, X, D, PB = ws.body
    if sigma == 0.0:
        q = problem.q
        P = PB if body and bf else ws.P
    else:   # the proximal subproblem (W + sigma I) r + (q - sigma r_k): explicit rows
        q = problem.q - sigma * rk
        P = ws.rows(sigma)
        body = False
    body = body and bf
    fw = ws.fws.get(mem)
    if fw is None:
        fw = ws.buffers(mem)
    sweeps, nh, status, err, errq = _nsgs_loop(
        ws.indptr, ws.indices, ws.data, P, q, problem.mu, c if has_c else ws.zeros, has_c, r, u, r_zero, tol,
        max_sweeps, t0, 0.0 if time_limit is None else float(time_limit), kf, ki, fw, ws.iw, body, node, G, X, D)
    hist = list(zip(fw[:nh].tolist(), fw[_NH:_NH + nh].tolist())) if history else []
    n = ws.stats.tolist()
    local = {"take_off": n[0], "stick": n[1], "slide_newton": n[2], "slide_bracket": n[3], "projection": n[4],
             "frictionless": n[5]}
    anderson = {"steps": n[7], "restarts": n[8]} if mem > 0 else None
    cache[_WORK_KEY] = ws
    return sweeps, hist, _STATUS[status], local, u, (err, errq), (None if n[6] < 0 else n[6]), anderson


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
        ``iterations`` = sweeps; ``info["updates"]`` = contact updates done;
        ``info["local"]`` = how the local problems were solved (counts per branch);
        ``info["remedy_at"]`` = the sweep where the stall remedy started, or None;
        ``info["anderson"]`` = {"steps": extrapolations, "restarts": safeguard restarts},
        or None when the option ``anderson`` is 0.
    """
    t0 = time.perf_counter()
    params = _params(options)
    n = problem.q.shape[0]
    r = np.zeros(n) if r0 is None else np.array(r0, dtype=np.float64)
    sweeps, hist, status, local, u, errors, remedy_at, anderson = _run(
        problem, tol=float(tol), max_sweeps=10000 if max_iter is None else int(max_iter), r=r, params=params,
        t0=t0, time_limit=time_limit, r_zero=r0 is None, history=history)
    return finish(problem, r, tol=tol, iterations=sweeps, status=status, t0=t0, history=hist, method="nsgs",
                  info={"updates": sweeps * (n // 3), "local": local, "remedy_at": remedy_at, "anderson": anderson},
                  u=u, errors=errors)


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
    inner = _check(Options(omega=opts.omega, max_check=opts.max_check, stall_sweeps=opts.stall_sweeps,
                           predict_sweeps=0, order=opts.order, remedy_omega=opts.remedy_omega,
                           remedy_sweeps=opts.remedy_sweeps))
    best_err, rbest = err, r.copy()
    while outer < max_outer:
        if err <= tol:
            status = "converged"
            break
        rk = r.copy()
        # the inner problem's own error is not the outer one; stop it on a fraction
        sub_tol = max(opts.inner_factor * err, 0.1 * tol)
        sw, _, inner_status, _, _, _, _, _ = _run(problem, tol=float(sub_tol), max_sweeps=int(opts.max_inner), r=r,
                                            params=inner, t0=t0, time_limit=None, sigma=float(sigma), rk=rk,
                                            history=False)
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
