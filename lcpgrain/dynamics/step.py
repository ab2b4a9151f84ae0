"""One Moreau-Jean step: detect -> assemble -> solve -> update -> ledger.

Scheme (Moreau 1988, Jean 1999), step h, theta in [1/2, 1]:

    M (v+ - v-) = h f + H r
    x+ = x- + h ((1 - theta) v- + theta v+)
    R+ = R- exp(h [(1 - theta) W- + theta W+]x)           (body-frame W = R^T w; Rodrigues)
    contact law on u+ = H^T v+ + w  (Coulomb-De Saxcé, cohesion-shifted cone)

Contacts are detected at the beginning of the step within the alert distance;
a contact enters the problem when its predicted gap g + h (1 - theta) u-_n is
<= 0 (Moreau's index set; 0 up to ``model.gap_tol``, 1e-6 of the body size, so
that round-off in a resting contact does not switch it off), or when it is bonded.
Between two tetrahedra of one intact fragment only the bonded points enter. With
bonds, detection (``detection="bonds"``, the default) therefore skips the pairs
inside a fragment and takes the points of the fully intact bond faces from the
bond table (:meth:`lcpgrain.dynamics.bonds.BondTable.detection_plan`);
``detection="all"`` detects every pair and drops the same contacts afterwards
(the same active contacts in the same order, except that there a fully intact face
can lose its points to a change of detected features).
The gyroscopic pseudo-torque -W x I W enters the free velocity explicitly. A step with no active contact
makes no solver call. The solver is warm-started from the previous step's
reactions of the contacts with the same persistent key.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

import lcpgrain
from lcpgrain import _fixed
from lcpgrain.dynamics.assembly import assemble, generalized_velocity
from lcpgrain.dynamics.detection import Contacts, Planes, detect
from lcpgrain.dynamics.energy import StepEnergy, kinetic_energy, step_energy
from lcpgrain.dynamics.model import Model, ModelError, State
from lcpgrain.geometry.rotations import rodrigues
from lcpgrain.problem import ContactProblem

__all__ = ["StepReport", "step", "detect_step", "wall_planes", "DETECTION_MODES", "CACHED_METHODS"]

DETECTION_MODES = ("bonds", "all")
"""How :func:`step` detects the contacts of bonded grains (see the module notes)."""

_DETECTION = "bonds"
"""The mode :func:`step` uses when none is given (tests and benchmarks switch it)."""


@dataclass
class StepReport:
    """What one step did.

    Attributes
    ----------
    n_detected, n_active : int
        Contact points found within the alert distance; those in the problem.
    solver : dict or None
        The SolveResult scalars (None when no solver call was needed).
    energy : StepEnergy
    times : dict
        Wall seconds of detect, assemble, solve, update, ledger.
    wall_impulse : (k, 3) N s
        Impulse of the contacts on each wall over the step (reaction force = / h).
    contacts : Contacts
        The active contacts (for output and bond bookkeeping).
    r : (m, 3) N s
        Their reactions.
    u : (m, 3) m/s
        Their relative velocities u+.
    """

    n_detected: int
    n_active: int
    solver: dict | None
    energy: StepEnergy
    times: dict
    wall_impulse: np.ndarray
    contacts: Contacts | None = None
    r: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    u: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    problem: object | None = None


#: tolerance of the position-correction solve (Model.overlap_correction): a fraction of a fraction
#: of an overlap, far below what the correction removes per step
CORRECTION_TOL = 1e-6


def _overlap_correction(model: Model, act, asm, bonded, h: float):
    """The pseudo-velocities (ndof,) of :attr:`Model.overlap_correction`, or None.

    On the unbonded contacts with g < 0: u = J v_p + beta g / h e_n, v_p = M^-1 J^T r_p,
    frictionless (u_n >= 0, r_n >= 0, u_n r_n = 0), solved by NSGS from r = 0.
    """
    beta = model.overlap_correction
    if beta <= 0.0:
        return None
    over = act.gap < -model.gap_tol
    if bonded is not None:
        over &= ~bonded
    sel = np.flatnonzero(over)
    if sel.size == 0:
        return None
    sub = asm.select(sel, None)
    P = sub.local()
    q = np.zeros(3 * sel.size)
    q[0::3] = beta * act.gap[sel] / h
    res = lcpgrain.solve(ContactProblem(P.W, q, np.zeros(sel.size)), method="nsgs", tol=CORRECTION_TOL,
                         history=False)
    return sub.velocity(res.r) - sub.v_free


def wall_planes(model: Model, state: State) -> Planes | None:
    """The walls at the state's positions as detection planes."""
    if not model.walls:
        return None
    return Planes.make(state.wall_point, np.array([w.normal for w in model.walls]))


def _with_compliance(problem, eps: np.ndarray):
    """The problem with W + diag(eps) (elastic bonds, ``elastic_bonds=True``), its split view shifted alike.

    The body form is not passed on (its W has no compliance).
    """
    import scipy.sparse as sp

    from lcpgrain.problem import ContactProblem

    W = (problem.W + sp.diags(eps)).tocsr()
    oi, ox, od, db, flag = problem.split_blocks
    db = db.copy()
    e = eps.reshape(-1, 3)
    for a in range(3):
        db[:, a, a] += e[:, a]
    # the FCLIB info of a dumped step records it too
    return ContactProblem(W, problem.q, problem.mu, problem.cohesion, ids=problem.ids,
                          info={**problem.info, "elastic_bonds": True}, source=problem.source,
                          split_blocks=(oi, ox, od, db, flag), elastic_bonds=True)


#: most re-solves of a step for held bond points (each multiplies their cohesion by the table's hold_factor)
HOLD_ROUNDS = 12


def _hold(model: Model, state: State, act, bonded, problem, res, opts):
    """Keep the held bond points (:attr:`lcpgrain.dynamics.bonds.BondTable.hold`) inside their cones.

    While the solution puts a held point on its shifted cone's boundary (where it would
    break), that point's cohesion is multiplied by the table's ``hold_factor`` and the step is solved
    again, warm-started from the last reactions (at most :data:`HOLD_ROUNDS` times).
    Returns (result, problem, scale): the problem solved last (its cohesion raised)
    and scale the new :attr:`BondState.scale` (nbp,), or None when nothing was raised
    (then the step is exactly the one without held points).
    """
    B = model.bonds
    scale = None
    for _ in range(HOLD_ROUNDS):
        k = B.held_at_limit(act, res.r.reshape(-1, 3), problem.cohesion, bonded, problem.mu)
        if k.size == 0:
            break
        if scale is None:
            base = state.bond_state.scale
            scale = np.ones(len(B)) if base is None else base.copy()
        scale[B._lookup(act.key[k])] *= B.hold_factor
        cohesion = problem.cohesion.copy()
        cohesion[k] *= B.hold_factor
        problem = _with_cohesion(problem, cohesion)
        res = lcpgrain.solve(problem, method=model.solver, tol=model.tol, max_iter=model.max_iter, r0=res.r,
                             history=False, **opts)
    return res, problem, scale


def _with_cohesion(problem, cohesion: np.ndarray):
    """The problem with another cohesion vector, its split view (independent of it) kept.

    The body form is not passed on: the re-solves of held points sweep W's rows.
    """
    from lcpgrain.problem import ContactProblem

    return ContactProblem(problem.W, problem.q, problem.mu, cohesion, problem.ids, info=problem.info,
                          source=problem.source, split_blocks=problem.split_blocks,
                          elastic_bonds=problem.elastic_bonds)


def _warm_start(state: State, keys: np.ndarray) -> np.ndarray | None:
    if state.keys.size == 0 or keys.size == 0:
        return None
    pos = np.searchsorted(state.keys, keys)
    pos = np.minimum(pos, state.keys.size - 1)
    hit = state.keys[pos] == keys
    if not hit.any():
        return None
    r0 = np.zeros((keys.size, 3))
    r0[hit] = state.r_prev[pos[hit]]
    return r0.reshape(-1)


def detect_step(model: Model, state: State, detection: str | None = None) -> Contacts:
    """The contacts :func:`step` detects at ``state`` (mode ``detection``, default :data:`_DETECTION`).

    "bonds": pairs inside an intact fragment are skipped, the fully intact bond faces
    come from the bond table; "all": every pair. Without bonds both are plain
    :func:`lcpgrain.dynamics.detection.detect`.

    Raises
    ------
    ModelError
        Unknown mode.
    """
    mode = _DETECTION if detection is None else detection
    if mode not in DETECTION_MODES:
        raise ModelError(f"detection must be one of {DETECTION_MODES}, got {mode!r}")
    planes = wall_planes(model, state)
    if model.bonds is None or mode == "all":
        return detect(model.shapes, state.x, state.R, model.alert, planes=planes, pairs_exclude=model.exclude_pairs)
    plan = model.bonds.detection_plan(state.bond_state)
    return detect(model.shapes, state.x, state.R, model.alert, planes=planes, pairs_exclude=model.exclude_pairs,
                  groups=plan.label, include_pairs=plan.include_pairs, face_contacts=plan.face_contacts)


CACHED_METHODS = ("auto", "condensed")
"""The solver methods that take a ``cache`` (:class:`lcpgrain.solvers.condensed.CondensationCache`)."""


def step(model: Model, state: State, *, keep_problem: bool = False, solver_options: dict | None = None,
         detection: str | None = None, solver_cache=None) -> tuple[State, StepReport]:
    """Advance ``state`` by one step of ``model``; returns the new state and a report.

    Parameters
    ----------
    model : Model
    state : State
        Not modified.
    keep_problem : bool
        Keep the step's ContactProblem in the report (for dumping to FCLIB).
    solver_options : dict, optional
        Extra options for :func:`lcpgrain.solve`.
    detection : {"bonds", "all"}, optional
        How bonded grains are detected (:func:`detect_step`); default :data:`_DETECTION`.
    solver_cache : lcpgrain.solvers.condensed.CondensationCache, optional
        Kept by the caller from step to step (a :class:`lcpgrain.dynamics.simulation.Simulation`
        keeps one): the rigid-fragment condensation reuses the factorisations of the
        fragments whose W_FF has not changed (the problem's ids are the contact keys).
        Passed to the solver as its option ``cache`` when ``model.solver`` is in
        :data:`CACHED_METHODS`, ignored otherwise.
    """
    h, theta, n = model.dt, model.theta, model.n
    times = {}
    t0 = time.perf_counter()
    contacts = detect_step(model, state, detection)
    t1 = time.perf_counter()
    times["detect"] = t1 - t0
    Minv = model.Minv
    v_minus = generalized_velocity(model, state)
    bonded = None
    w_bond_all = None
    if model.bonds is not None:
        bonded, cohesion_all, w_bond_all = model.bonds.match(contacts, state)
    # Moreau's index set on the predicted gap (bonded contacts always in)
    asm_all = assemble(model, state, contacts, None, Minv, gyro=model.gyroscopic)
    fw = model.force_walls
    implicit = None
    if any(model.walls[k].spring_driven for k in fw):
        # spring-driven walls: their force depends on the state (explicit, or the theta rule
        # with the spring in the iteration mass: Wall.spring)
        dofs = 6 * n + np.arange(len(fw))
        Fw = model.wall_drive_forces(state)
        if any(model.walls[k].spring == "implicit" for k in fw):
            implicit = (dofs, model.iteration_masses() - model.wall_masses())
        extra = Fw - asm_all.f_ext[dofs]
        asm_all.f_ext = asm_all.f_ext.copy()
        asm_all.f_ext[dofs] = Fw
        asm_all.v_free = asm_all.v_free.copy()
        asm_all.v_free[dofs] += h * np.asarray(Minv[dofs, dofs]).reshape(-1) * extra
    u_minus_all = asm_all.relative_velocity(v_minus)
    g_pred = contacts.gap + h * (1.0 - theta) * u_minus_all[0::3]
    active = g_pred <= model.gap_tol
    if bonded is not None:
        # inside an intact fragment the tetrahedra move as one body: their unbonded
        # contacts (shared edges and vertices, e.g. every tetrahedron of a star split
        # touches every other at the centroid) are redundant with the bonds and, with
        # arbitrary normals, can contradict the bonds' drift correction: leave them out
        _, label = model.bonds.fragments(state.bond_state)
        grains = contacts.body_b < n
        same = np.zeros(len(contacts), dtype=bool)
        same[grains] = label[contacts.body_a[grains]] == label[contacts.body_b[grains]]
        active &= ~same
        active |= bonded
    idx = np.flatnonzero(active)
    act = contacts.select(idx)
    cohesion = None
    if bonded is not None:
        c = cohesion_all[idx]
        cohesion = c if c.any() else None
    if idx.size == len(contacts) and cohesion is None:
        asm = asm_all
        u_minus = u_minus_all
    else:
        asm = asm_all.select(idx, cohesion)
        u_minus = u_minus_all[(3 * idx[:, None] + np.arange(3)[None, :]).ravel()]
    w_stab = None
    eps = None
    if w_bond_all is not None and bonded.any():
        w_stab = w_bond_all[idx].reshape(-1)
        asm.w = asm.w + w_stab
        u_minus = u_minus + w_stab
        eps_all = model.bonds.compliance(contacts)
        if eps_all is not None:
            e = np.where(bonded[idx], eps_all[idx], 0.0)
            eps = np.repeat(e, 3) if e.any() else None
    t2 = time.perf_counter()
    times["assemble"] = t2 - t1
    m = len(act)
    solver = None
    problem = None
    hold_scale = None
    if m:
        problem = asm.local(ids=act.key)
        if eps is not None:
            problem = _with_compliance(problem, eps)
        r0 = _warm_start(state, act.key)
        opts = dict(solver_options or {})
        if solver_cache is not None and model.solver in CACHED_METHODS:
            opts.setdefault("cache", solver_cache)
        res = lcpgrain.solve(problem, method=model.solver, tol=model.tol, max_iter=model.max_iter, r0=r0,
                             history=False, **opts)
        if model.bonds is not None and model.bonds.hold is not None and cohesion is not None:
            res, problem, hold_scale = _hold(model, state, act, bonded[idx], problem, res, opts)
            if hold_scale is not None:
                cohesion = asm.cohesion = problem.cohesion
        r = res.r
        solver = res.scalars()
        v_plus = asm.velocity(r)
        u_plus = asm.relative_velocity(v_plus)
    else:
        r = np.zeros(0)
        v_plus = asm.v_free.copy()
        u_plus = np.zeros(0)
    v_corr = _overlap_correction(model, act, asm, bonded[idx] if bonded is not None else None, h) if m else None
    t3 = time.perf_counter()
    times["solve"] = t3 - t2
    # update
    new = state.copy()
    V_theta = (1.0 - theta) * v_minus + theta * v_plus
    if v_corr is not None:      # positions only (Model.overlap_correction)
        V_theta = V_theta + v_corr
    Vb = V_theta[:6 * n].reshape(n, 6)
    Vp = v_plus[:6 * n].reshape(n, 6)
    new.x = state.x + h * Vb[:, :3]
    new.R = _fixed.matmul(state.R, rodrigues(h * Vb[:, 3:]))
    new.v = Vp[:, :3].copy()
    new.w = np.einsum("nij,nj->ni", new.R, Vp[:, 3:])
    for j, k in enumerate(model.force_walls):
        nrm = np.asarray(model.walls[k].normal)
        new.wall_point[k] = state.wall_point[k] + h * V_theta[6 * n + j] * nrm
        new.wall_velocity[k] = v_plus[6 * n + j] * nrm
    for k, wl in enumerate(model.walls):
        if wl.mode == "velocity":
            new.wall_point[k] = state.wall_point[k] + h * state.wall_velocity[k]
    new.t = state.t + h
    new.step = state.step + 1
    order = np.argsort(act.key, kind="stable") if m else np.zeros(0, dtype=np.int64)
    new.keys = act.key[order] if m else np.zeros(0, dtype=np.int64)
    new.r_prev = r.reshape(-1, 3)[order] if m else np.zeros((0, 3))
    if model.bonds is not None:
        new.bond_state = model.bonds.update(state.bond_state, act, r.reshape(-1, 3), cohesion, bonded[idx],
                                            asm.mu, new.step)
        if hold_scale is not None:
            new.bond_state.scale = hold_scale
    t4 = time.perf_counter()
    times["update"] = t4 - t3
    # ledger
    K_minus = kinetic_energy(model, v_minus)
    K_plus = kinetic_energy(model, v_plus)
    dU = float(-np.sum(model.mass[:, None] * model.gravity[None, :] * (new.x - state.x)))
    u_plus_law = u_plus
    elastic = None
    if eps is not None and m:
        # elastic bonds: the law holds for u + eps r, a constant over the step like the
        # drift term d / h; on those rows the ledger books the springs' work as E_bond
        u_minus = u_minus + eps * r
        u_plus_law = u_plus + eps * r
        w_stab = w_stab + eps * r
        elastic = eps > 0
    f_applied = asm.f_ext
    if implicit is not None:
        # the force the walls felt: what the iteration mass's extra part took from the free velocity
        dofs, dm = implicit
        f_applied = f_applied.copy()
        f_applied[dofs] -= dm * (v_plus[dofs] - v_minus[dofs]) / h
    energy = step_energy(h=h, f=f_applied, f_gyro=asm.f_gyro, v_minus=v_minus, v_plus=v_plus, r=r,
                         u_minus=u_minus, u_plus=u_plus_law, mu=asm.mu, c=cohesion, w_walls=asm.w_walls,
                         K_minus=K_minus, K_plus=K_plus, dU_gravity=dU, w_stab=w_stab, elastic=elastic)
    # impulse on each wall: + F^T r for the contacts whose body_b is the wall
    wall_imp = np.zeros((len(model.walls), 3))
    if m and model.walls:
        on_wall = act.body_b >= n
        if on_wall.any():
            F = act.frames()[on_wall]
            imp = np.einsum("kij,ki->kj", F, r.reshape(-1, 3)[on_wall])
            np.add.at(wall_imp, act.body_b[on_wall] - n, imp)
    times["ledger"] = time.perf_counter() - t4
    report = StepReport(n_detected=len(contacts), n_active=m, solver=solver, energy=energy, times=times,
                        wall_impulse=wall_imp, contacts=act, r=r.reshape(-1, 3), u=u_plus.reshape(-1, 3),
                        problem=problem if keep_problem else None)
    return new, report
