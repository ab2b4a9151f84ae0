"""Constant model and mutable state of an NSCD simulation of rigid convex bodies.

:class:`Model` holds what does not change during a run (shapes, masses, inertia,
walls, gravity, time step, friction, bonds); :class:`State` holds what does
(positions, orientations, velocities, wall positions, bond status, the previous
reactions for the warm start). Units SI: m, kg, s, N.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from lcpgrain import _fixed
from lcpgrain.geometry import GeometryError
from lcpgrain.geometry.shapes import ShapeTable

__all__ = ["Wall", "Model", "State", "ModelError", "make_model", "initial_state"]

DEFAULT_DENSITY = 2650.0  # kg/m^3 (quartz, as in the study)


class ModelError(ValueError):
    """A model or a state is malformed; the message names the field and the value."""


@dataclass(frozen=True)
class Wall:
    """A plane wall (or plate face) bounding the sample.

    Attributes
    ----------
    point : (3,) m
        A point of the plane at t = 0.
    normal : (3,)
        Unit normal pointing into the sample.
    mode : {"fixed", "velocity", "force"}
        Fixed; driven at the imposed ``velocity`` (kinematic, no dof); or driven by
        the imposed ``force`` along its normal (one translational dof of mass ``mass``).
    velocity : (3,) m/s
        Imposed velocity of a "velocity" wall (initial velocity of a "force" wall
        along its normal is ``velocity . normal``).
    force : float, N
        Imposed force along ``normal`` (into the sample when > 0) of a "force" wall.
    mass : float, kg
        Mass of the dof of a "force" wall.
    stiffness : float, N/m
        A "force" wall with stiffness k > 0 is driven through a spring (a testing
        machine's compliance): its force is force + k (V_d t - s) + damping (V_d - V),
        with s its displacement along the normal, V its speed and V_d = velocity . normal
        the speed of the spring's far end (V_d t becomes V_d t + X_0 once the state's
        :attr:`State.wall_drive` is set).
    damping : float, N s/m
        Dashpot in parallel with that spring.
    spring : {"explicit", "implicit"}
        How the step treats the spring and dashpot. "explicit" (default): their force at
        the start of the step; h must stay below :func:`spring_step_limit` (sqrt(mass / k)
        at critical damping). "implicit": the theta rule on the force, as Moreau-Jean
        treats linear forces (Jean 1999; Siconos' MoreauJeanOSI): the wall's iteration
        mass is mass + theta h c + theta^2 h^2 k (:meth:`Model.iteration_masses`), stable
        at any h for theta >= 1/2.
    mu : float or None
        Friction of grain-wall contacts (the model's ``mu_wall`` when None).
    name : str
    """

    point: tuple
    normal: tuple
    mode: str = "fixed"
    velocity: tuple = (0.0, 0.0, 0.0)
    force: float = 0.0
    mass: float = 1.0
    mu: float | None = None
    name: str = ""
    stiffness: float = 0.0
    damping: float = 0.0
    spring: str = field(default="explicit", metadata={"fingerprint": "unless-default"})  # keeps older checkpoints valid

    def __post_init__(self):
        p = np.asarray(self.point, dtype=float).reshape(-1)
        n = np.asarray(self.normal, dtype=float).reshape(-1)
        v = np.asarray(self.velocity, dtype=float).reshape(-1)
        label = f"wall '{self.name}'" if self.name else "wall"
        if p.size != 3 or n.size != 3 or v.size != 3:
            raise ModelError(f"{label}: point, normal and velocity must have 3 components")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n)) and np.all(np.isfinite(v))):
            raise ModelError(f"{label}: point, normal and velocity must be finite")
        nn = _fixed.norm(n)
        if nn == 0:
            raise ModelError(f"{label}: normal is zero")
        if self.mode not in ("fixed", "velocity", "force"):
            raise ModelError(f"{label}: mode must be 'fixed', 'velocity' or 'force', got {self.mode!r}")
        if self.mode == "force" and not (np.isfinite(self.mass) and self.mass > 0):
            raise ModelError(f"{label}: mass must be > 0 for a force-driven wall, got {self.mass!r}")
        for nm in ("stiffness", "damping"):
            v_ = getattr(self, nm)
            if not (np.isfinite(v_) and v_ >= 0):
                raise ModelError(f"{label}: {nm} must be >= 0 and finite, got {v_!r}")
        if self.spring not in ("explicit", "implicit"):
            raise ModelError(f"{label}: spring must be 'explicit' or 'implicit', got {self.spring!r}")
        if not np.isfinite(self.force):
            raise ModelError(f"{label}: force must be finite, got {self.force!r}")
        if self.mu is not None and not (np.isfinite(self.mu) and self.mu >= 0):
            raise ModelError(f"{label}: mu must be >= 0, got {self.mu!r}")
        object.__setattr__(self, "point", tuple(p.tolist()))
        object.__setattr__(self, "normal", tuple((n / nn).tolist()))
        object.__setattr__(self, "velocity", tuple(v.tolist()))

    @property
    def spring_driven(self) -> bool:
        """A "force" wall driven through its spring or dashpot (stiffness or damping > 0)."""
        return self.mode == "force" and (self.stiffness > 0 or self.damping > 0)


@dataclass(frozen=True, eq=False)
class Model:
    """Constant part of a simulation.

    Attributes
    ----------
    shapes : ShapeTable
        Convex body shapes (body frames).
    mass : (n,) kg
    inertia : (n, 3, 3) kg m^2
        Body-frame inertia tensors about the centroids.
    inv_inertia : (n, 3, 3) 1/(kg m^2)
    walls : tuple of Wall
    gravity : (3,) m/s^2
    dt : float, s
        Time step h.
    theta : float
        Moreau-Jean parameter in [0.5, 1] (0.5: midpoint, energy-consistent ledger).
    mu : float
        Grain-grain friction coefficient.
    mu_wall : float
        Grain-wall friction coefficient (a wall's own ``mu`` overrides it).
    alert : float, m
        Detection alert distance.
    bonds : object or None
        Bond table of breakable grains (:mod:`lcpgrain.dynamics.bonds`); None when no
        body is bonded (no cohesion terms at all).
    exclude_pairs : (k, 2) int64 or None
        Body pairs never tested for contact.
    solver : str
        Method passed to :func:`lcpgrain.solve` each step.
    tol : float
        Solver tolerance (Siconos error).
    max_iter : int or None
        Solver iteration cap.
    gyroscopic : bool
        Include the explicit gyroscopic pseudo-torque -W x I W (body frame).
    overlap_correction : float
        Fraction beta in [0, 1] of the unbonded contacts' overlaps (gaps g < 0) removed per
        step by a position correction (split impulse): a frictionless contact problem on
        the overlapping contacts for pseudo-velocities v_p with ``J_n v_p >= -beta g / h``,
        added to the position update only, so that the velocities, the contact law and the
        ledger's kinetic and dissipated energies are those of the step without it. 0
        (default): none, Moreau-Jean's velocity-level step alone, where an overlap stays as
        deep as the step that made it (Acary, Brogliato 2008, Numerical methods for
        nonsmooth dynamical systems, ch. 10: velocity-level schemes drift in position).
    """

    shapes: ShapeTable
    mass: np.ndarray
    inertia: np.ndarray
    inv_inertia: np.ndarray
    walls: tuple = ()
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    dt: float = 1e-4
    theta: float = 0.5
    mu: float = 0.4
    mu_wall: float = 0.4
    alert: float = 1e-3
    bonds: object | None = None
    exclude_pairs: np.ndarray | None = None
    solver: str = "auto"
    tol: float = 1e-8
    max_iter: int | None = None
    gyroscopic: bool = True
    overlap_correction: float = field(default=0.0, metadata={"fingerprint": "unless-default"})

    @property
    def n(self) -> int:
        """Number of rigid bodies (walls not counted)."""
        return self.shapes.n_bodies

    @property
    def force_walls(self) -> list[int]:
        """Indices of the force-driven walls (each one dof after the 6n body dofs)."""
        return [k for k, w in enumerate(self.walls) if w.mode == "force"]

    @property
    def ndof(self) -> int:
        """6 per body plus 1 per force-driven wall."""
        return 6 * self.n + len(self.force_walls)

    @cached_property
    def Minv(self):
        """Inverse of the iteration matrix (ndof, ndof), sparse, constant (body-frame angular dofs).

        The inverse mass matrix, with :meth:`iteration_masses` on the force-driven walls."""
        from lcpgrain.dynamics.assembly import mass_matrix

        return mass_matrix(self, inverse=True)

    def wall_masses(self) -> np.ndarray:
        """(k_force,) kg: the mass of each force-driven wall."""
        return np.array([self.walls[k].mass for k in self.force_walls], dtype=float)

    def iteration_masses(self) -> np.ndarray:
        """(k_force,) kg: the mass of each force-driven wall in the step's iteration matrix.

        ``mass + theta h damping + theta^2 h^2 stiffness`` for a wall with an implicit
        spring (Wall ``spring="implicit"``), ``mass`` otherwise."""
        out = self.wall_masses()
        h, th = self.dt, self.theta
        for j, k in enumerate(self.force_walls):
            w = self.walls[k]
            if w.spring == "implicit":
                out[j] = w.mass + th * h * w.damping + th * th * h * h * w.stiffness
        return out

    @cached_property
    def gap_tol(self) -> float:
        """Predicted gaps below this (m) count as closed: 1e-6 x the smallest bounding radius.

        A resting contact drifts open by the solver's velocity residual (``tol * |q|`` per
        step); without this margin it would switch off, the body would fall for a step
        and hit again (docs/tuning.md, Engine step and ledger). Contacts open by less
        than this are kept in the problem, where Signorini's law only forbids approach."""
        return 1e-6 * float(self.shapes.radius.min())

    def wall_drive_forces(self, state) -> np.ndarray:
        """(k_force,) N: the force along its normal of each force-driven wall in the step from ``state``.

        Its force at ``state``; for a wall with an implicit spring plus theta h k (V_d - V),
        so that with the iteration mass of :meth:`iteration_masses` the step's force on it
        is (1 - theta) F(t) + theta F(t + h), F at the wall's end-of-step position and speed."""
        out = np.zeros(len(self.force_walls))
        drive = state.drive(self.walls)
        for j, k in enumerate(self.force_walls):
            w = self.walls[k]
            nrm = np.asarray(w.normal)
            F = w.force
            if w.spring_driven:
                vd, x0 = float(drive[k, 0]), float(drive[k, 1])
                s = float(_fixed.dot(state.wall_point[k] - np.asarray(w.point), nrm))
                V = float(_fixed.dot(state.wall_velocity[k], nrm))
                F += w.stiffness * (vd * state.t + x0 - s) + w.damping * (vd - V)
                if w.spring == "implicit" and w.stiffness > 0:
                    F += self.theta * self.dt * w.stiffness * (vd - V)
            out[j] = F
        return out

    def replace(self, **kw) -> "Model":
        """A copy with some fields changed (validated again)."""
        return make_model_from(dataclasses.replace(self, **kw))


def spring_step_limit(stiffness: float, mass: float, damping: float = 0.0) -> float:
    """Largest stable time step (s) of a spring-driven wall in the Moreau-Jean step (theta = 1/2).

    The spring and dashpot forces are explicit (evaluated at the start of the
    step). With omega = sqrt(k / m) and zeta = c / (2 sqrt(k m)) the spectral
    radius of the step's amplification matrix stays <= 1 for
    h < min(4 zeta, 1 / zeta) / omega (found numerically, checked in
    tests/test_spring_wall.py): sqrt(m / k) at critical damping, 2 sqrt(m / k) at
    zeta = 1/2, and 0 without damping (an undamped explicit spring gains energy
    at every step size). A dashpot alone: h < 2 m / c. inf when k = c = 0.
    """
    if stiffness <= 0 and damping <= 0:
        return float("inf")
    if stiffness <= 0:
        return 2.0 * mass / damping
    omega = np.sqrt(stiffness / mass)
    zeta = damping / (2.0 * np.sqrt(stiffness * mass))
    return float(min(4.0 * zeta, 1.0 / zeta) / omega) if zeta > 0 else 0.0


def make_model_from(model: Model) -> Model:
    """Validate a Model built by hand or by ``dataclasses.replace``."""
    n = model.n
    for name, shape in (("mass", (n,)), ("inertia", (n, 3, 3)), ("inv_inertia", (n, 3, 3))):
        a = getattr(model, name)
        if a.shape != shape:
            raise ModelError(f"model field '{name}' has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ModelError(f"model field '{name}' has non-finite values")
    if (model.mass <= 0).any():
        i = int(np.argmin(model.mass))
        raise ModelError(f"model field 'mass' is not positive ({model.mass[i]}) for body {i}")
    if not (np.isfinite(model.dt) and model.dt > 0):
        raise ModelError(f"model field 'dt' must be > 0, got {model.dt!r}")
    if not (0.5 <= model.theta <= 1.0):
        raise ModelError(f"model field 'theta' must be in [0.5, 1], got {model.theta!r}")
    for name in ("mu", "mu_wall"):
        v = getattr(model, name)
        if not (np.isfinite(v) and v >= 0):
            raise ModelError(f"model field '{name}' must be >= 0, got {v!r}")
    if not (np.isfinite(model.alert) and model.alert >= 0):
        raise ModelError(f"model field 'alert' must be >= 0, got {model.alert!r}")
    if model.bonds is not None:
        if abs(model.bonds.dt - model.dt) > 1e-15 * model.dt:
            raise ModelError(f"bonds were built for dt = {model.bonds.dt!r} s, the model has dt = {model.dt!r} s")
        if model.bonds.n_bodies != n:
            raise ModelError(f"bonds were built for {model.bonds.n_bodies} bodies, the model has {n}")
    for k, w in enumerate(model.walls):
        if w.spring_driven and w.spring == "explicit":
            lim = spring_step_limit(w.stiffness, w.mass, w.damping)
            if model.dt >= lim:
                raise ModelError(f"wall {k} ({w.name or 'unnamed'}): dt = {model.dt!r} s is too large for its spring "
                                 f"(k = {w.stiffness:g} N/m, mass {w.mass:g} kg, damping {w.damping:g} N s/m): "
                                 f"keep dt < {lim:.3g} s" + (" (an undamped spring is unstable at any dt: give "
                                                              "it damping)" if lim == 0 else ""))
    g = np.asarray(model.gravity, dtype=float).reshape(-1)
    if g.size != 3 or not np.all(np.isfinite(g)):
        raise ModelError(f"model field 'gravity' must be 3 finite components, got {model.gravity!r}")
    _check_solver_fields(model)
    if model.exclude_pairs is not None:
        ex = np.asarray(model.exclude_pairs)
        hi = n + len(model.walls)
        if ex.ndim != 2 or ex.shape[1] != 2 or ex.dtype.kind not in "iu":
            raise ModelError(f"model field 'exclude_pairs' must be a (k, 2) integer array, got shape {ex.shape} "
                             f"dtype {ex.dtype}")
        if ex.size and (ex.min() < 0 or ex.max() >= hi):
            raise ModelError(f"model field 'exclude_pairs' has a body index out of range [0, {hi}) "
                             f"(bodies then walls): {int(ex.min()) if ex.min() < 0 else int(ex.max())}")
    object.__setattr__(model, "gravity", g)
    return model


def _check_solver_fields(model: Model) -> None:
    """solver a registered method, tol > 0 finite, max_iter None or an integer >= 1, gyroscopic a bool."""
    from lcpgrain.solvers import registered

    if not isinstance(model.solver, str) or model.solver not in registered():
        raise ModelError(f"model field 'solver' must be one of {', '.join(registered())}, got {model.solver!r}")
    tol = model.tol
    if isinstance(tol, (bool, np.bool_)) or not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise ModelError(f"model field 'tol' must be > 0 and finite, got {tol!r}")
    mi = model.max_iter
    if mi is not None and (isinstance(mi, (bool, np.bool_)) or not isinstance(mi, (int, np.integer)) or mi < 1):
        raise ModelError(f"model field 'max_iter' must be None or an integer >= 1, got {mi!r}")
    if not isinstance(model.gyroscopic, (bool, np.bool_)):
        raise ModelError(f"model field 'gyroscopic' must be True or False, got {model.gyroscopic!r}")
    b = model.overlap_correction
    if isinstance(b, (bool, np.bool_)) or not (isinstance(b, (int, float)) and 0.0 <= b <= 1.0):
        raise ModelError(f"model field 'overlap_correction' must be in [0, 1], got {b!r}")


def make_model(shapes: ShapeTable, *, density: float = DEFAULT_DENSITY, walls=(), gravity=(0.0, 0.0, -9.81),
               dt: float = 1e-4, theta: float = 0.5, mu: float = 0.4, mu_wall: float | None = None,
               alert: float | None = None, bonds=None, exclude_pairs=None, solver: str = "auto",
               tol: float = 1e-8, max_iter: int | None = None, gyroscopic: bool = True,
               overlap_correction: float = 0.0) -> Model:
    """Build a validated :class:`Model` from a shape table.

    Parameters
    ----------
    shapes : ShapeTable
        Body shapes; their volumes and unit-density inertia give mass and inertia.
    density : float or (n,) array, kg/m^3
        Default 2650 (quartz).
    walls : sequence of Wall
    gravity : (3,) m/s^2
    dt : float, s
    theta : float
    mu, mu_wall : float
        Friction grain-grain and grain-wall (mu_wall defaults to mu).
    alert : float, m
        Default 5 % of the smallest bounding radius.
    bonds, exclude_pairs, solver, tol, max_iter, gyroscopic, overlap_correction
        See :class:`Model`.
    """
    if not isinstance(shapes, ShapeTable):
        raise ModelError(f"shapes must be a ShapeTable, got {type(shapes).__name__}")
    try:
        rho = np.broadcast_to(np.asarray(density, dtype=float), (shapes.n_bodies,))
    except (TypeError, ValueError):
        raise ModelError(f"density must be a number or one per body ({shapes.n_bodies}) in kg/m^3, "
                         f"got {density!r}") from None
    if not np.all(np.isfinite(rho)) or (rho <= 0).any():
        raise ModelError(f"density must be > 0 and finite, got {density!r}")
    mass = rho * shapes.volume
    inertia = rho[:, None, None] * shapes.inertia
    inv_inertia = _fixed.inv3(inertia)
    if not np.all(np.isfinite(inv_inertia)):
        raise ModelError("a body has a singular inertia tensor (degenerate shape)")
    walls = tuple(walls)
    for k, w in enumerate(walls):
        if not isinstance(w, Wall):
            raise ModelError(f"walls[{k}] is not a Wall: {type(w).__name__}")
    if alert is None:
        alert = 0.05 * float(shapes.radius.min())
    ex = None if exclude_pairs is None else np.asarray(exclude_pairs, dtype=np.int64).reshape(-1, 2)
    model = Model(shapes=shapes, mass=mass, inertia=inertia, inv_inertia=inv_inertia, walls=walls,
                  gravity=np.asarray(gravity, dtype=float), dt=float(dt), theta=float(theta), mu=float(mu),
                  mu_wall=float(mu if mu_wall is None else mu_wall), alert=float(alert), bonds=bonds,
                  exclude_pairs=ex, solver=solver, tol=float(tol), max_iter=max_iter, gyroscopic=bool(gyroscopic),
                  overlap_correction=overlap_correction)
    return make_model_from(model)


@dataclass
class State:
    """Mutable state of a simulation.

    Attributes
    ----------
    t : float, s
    step : int
    x : (n, 3) m
        Centroid positions.
    R : (n, 3, 3)
        Body-to-world rotations (kept orthonormal).
    v : (n, 3) m/s
        Centroid velocities.
    w : (n, 3) rad/s
        Angular velocities, world frame (the step works with R^T w, body frame).
    wall_point : (k, 3) m
        Current point of each wall (the normal is constant).
    wall_velocity : (k, 3) m/s
        Current velocity of each wall.
    keys : (m,) int64
        Contact keys of the previous step (sorted), for the warm start.
    r_prev : (m, 3) N s
        Reactions of those contacts.
    bond_state : object or None
        Bond status (which contact points are still bonded), see dynamics.bonds.
    wall_drive : (k, 2) or None
        The far end of each wall's spring (a "force" wall with stiffness or damping):
        its speed V_d along the normal (m/s) and an offset X_0 (m), its displacement
        being V_d t + X_0. None (default): every wall's own ``velocity . normal`` and 0;
        :meth:`set_drive_speed` changes a speed from the current time on.
    """

    t: float
    step: int
    x: np.ndarray
    R: np.ndarray
    v: np.ndarray
    w: np.ndarray
    wall_point: np.ndarray
    wall_velocity: np.ndarray
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    r_prev: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    bond_state: object | None = None
    # at None left out of checkpoints, and None when a checkpoint has none (written before it existed)
    wall_drive: np.ndarray | None = field(default=None, metadata={"checkpoint": "optional"})

    def copy(self) -> "State":
        """A deep copy (arrays copied)."""
        return State(self.t, self.step, self.x.copy(), self.R.copy(), self.v.copy(), self.w.copy(),
                     self.wall_point.copy(), self.wall_velocity.copy(), self.keys.copy(), self.r_prev.copy(),
                     None if self.bond_state is None else self.bond_state.copy(),
                     None if self.wall_drive is None else self.wall_drive.copy())

    def drive(self, walls) -> np.ndarray:
        """(k, 2) the far ends' speeds (m/s) and offsets (m) of ``walls`` (:attr:`wall_drive`)."""
        if self.wall_drive is not None:
            return self.wall_drive
        return np.array([[float(_fixed.dot(w.velocity, np.asarray(w.normal))), 0.0] for w in walls],
                        dtype=float).reshape(-1, 2)

    def set_drive_speed(self, walls, k: int, speed: float) -> None:
        """Drive the far end of wall ``k``'s spring at ``speed`` (m/s along its normal) from time t on.

        The offset changes by (V_old - V_new) t, so the far end does not jump.
        """
        if not (isinstance(speed, (int, float, np.floating)) and math.isfinite(speed)):
            raise _state_error("wall_drive", f"speed must be a finite number of m/s, got {speed!r}")
        d = self.drive(walls).copy()
        old = float(d[k, 0])
        if float(speed) == old:
            return
        d[k, 1] = d[k, 1] + (old - float(speed)) * self.t
        d[k, 0] = float(speed)
        self.wall_drive = d


def _state_error(name: str, what: str) -> ModelError:
    exc = ModelError(f"state field '{name}' {what}")
    exc.field = name
    return exc


def validate_state(model: Model, state: State) -> None:
    """Check that ``state`` fits ``model``: shapes, dtypes, finite values, orthonormal rotations.

    Raises
    ------
    ModelError
        Naming the state field at fault (the exception's ``field`` attribute too).
    """
    if not isinstance(state, State):
        raise ModelError(f"state must be a State, got {type(state).__name__}")
    n, k = model.n, len(model.walls)
    if not (isinstance(state.t, (int, float, np.integer, np.floating)) and math.isfinite(state.t)):
        raise _state_error("t", f"must be a finite time in s, got {state.t!r}")
    if isinstance(state.step, bool) or not isinstance(state.step, (int, np.integer)) or state.step < 0:
        raise _state_error("step", f"must be an integer >= 0, got {state.step!r}")
    m = None
    for name, shape, kind in (("x", (n, 3), "f"), ("R", (n, 3, 3), "f"), ("v", (n, 3), "f"), ("w", (n, 3), "f"),
                              ("wall_point", (k, 3), "f"), ("wall_velocity", (k, 3), "f"),
                              ("keys", None, "i"), ("r_prev", None, "f")):
        a = getattr(state, name)
        if not isinstance(a, np.ndarray):
            raise _state_error(name, f"must be a numpy array, got {type(a).__name__}")
        if a.dtype.kind != kind or a.dtype.itemsize != 8:
            raise _state_error(name, f"has dtype {a.dtype}, expected {'float64' if kind == 'f' else 'int64'}")
        if name == "keys":
            if a.ndim != 1:
                raise _state_error(name, f"has shape {a.shape}, expected (m,)")
            m = a.size
            if m > 1 and not np.all(a[1:] > a[:-1]):
                raise _state_error(name, "must be sorted and unique (the warm-start lookup needs it)")
            continue
        if name == "r_prev":
            shape = (m, 3)
        if a.shape != shape:
            raise _state_error(name, f"has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero((~np.isfinite(a.reshape(a.shape[0], -1))).any(axis=1))[0])
            raise _state_error(name, f"has a non-finite value (row {i})")
    if n:
        err = np.abs(np.einsum("nji,njk->nik", state.R, state.R) - np.eye(3)).max(axis=(1, 2))
        if (err > 1e-6).any() or (_fixed.det3(state.R) <= 0).any():
            i = int(np.argmax(np.maximum(err, (_fixed.det3(state.R) <= 0) * 1.0)))
            raise _state_error("R", f"is not a proper rotation for body {i} (|R^T R - I| = {err[i]:.3g})")
    bs = state.bond_state
    if model.bonds is None:
        if bs is not None:
            raise _state_error("bond_state", "is set but the model has no bonds")
    else:
        nbp = len(model.bonds)
        if bs is None:
            raise _state_error("bond_state", "is missing: the model has bonds")
        for name, dt in (("intact", np.bool_), ("broken_step", np.int64)):
            a = getattr(bs, name, None)
            if not isinstance(a, np.ndarray) or a.shape != (nbp,) or a.dtype != dt:
                got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
                raise _state_error(f"bond_state/{name}", f"must be a ({nbp},) {np.dtype(dt)} array, got {got}")
        sc = getattr(bs, "scale", None)
        if sc is not None and (not isinstance(sc, np.ndarray) or sc.shape != (nbp,) or not np.all(sc >= 1.0)):
            got = f"{sc.dtype} {sc.shape}" if isinstance(sc, np.ndarray) else type(sc).__name__
            raise _state_error("bond_state/scale", f"must be None or a ({nbp},) float array >= 1, got {got}")
    wd = state.wall_drive
    if wd is not None and not (isinstance(wd, np.ndarray) and wd.shape == (k, 2) and wd.dtype == np.float64
                               and np.all(np.isfinite(wd))):
        got = f"{wd.dtype} {wd.shape}" if isinstance(wd, np.ndarray) else type(wd).__name__
        raise _state_error("wall_drive", f"must be None or a finite ({k}, 2) float64 array, got {got}")


def initial_state(model: Model, v=None, w=None) -> State:
    """State at t = 0: bodies at their reference pose, given or zero velocities."""
    n = model.n
    vel = {}
    for name, a in (("v", v), ("w", w)):
        if a is None:
            vel[name] = np.zeros((n, 3))
            continue
        try:
            a = np.array(a, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"initial velocities '{name}' must be numeric, got {type(a).__name__}") from None
        if a.size != 3 * n:
            raise ModelError(f"initial velocities '{name}' must have shape ({n}, 3), got {a.shape}")
        vel[name] = a.reshape(n, 3)
    v, w = vel["v"], vel["w"]
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        raise ModelError("initial velocities must be finite")
    wp = np.array([wl.point for wl in model.walls], dtype=float).reshape(-1, 3)
    wv = np.array([wl.velocity if wl.mode == "velocity" else
                   (_fixed.dot(wl.velocity, wl.normal) * np.asarray(wl.normal)
                    if (wl.mode == "force" and not wl.spring_driven) else (0.0, 0.0, 0.0))
                   for wl in model.walls], dtype=float).reshape(-1, 3)
    bond_state = None if model.bonds is None else model.bonds.initial_state()
    return State(0.0, 0, model.shapes.centroid.copy(), model.shapes.rotation.copy(), v, w, wp, wv,
                 bond_state=bond_state)

