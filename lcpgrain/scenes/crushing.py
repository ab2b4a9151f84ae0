"""Single-grain crushing between two rigid plates (the study's first experiment).

One breakable grain (tetrahedra bonded by the cohesive Mohr-Coulomb law of
:mod:`lcpgrain.dynamics.bonds`) rests on its largest face on a fixed lower
plate; the upper plate comes down at constant speed through the testing
machine's compliance: a plate of mass ``plate_mass`` pushed by a spring of
stiffness ``machine_stiffness`` whose far end moves at ``velocity`` (with a
dashpot at half the critical damping). A rigid grain between a kinematically
driven rigid plate and a fixed one is an infeasible constraint from the first
contact (no rigid motion lets the plate advance), so the force is whatever the
solver's tolerance and iteration cap leave (LMGC90: 338 to 1446 N for one grain
across time steps); through the machine spring the force rises at k v and the
grain fails when its bonds cannot carry it, a well-posed limit load.
F(t) is the force of the grain on the upper plate, F_R its peak before the
first large drop (the force falls below ``drop`` x the running peak while bonds
break), sigma_R = F_R / d^2 with d the grain's largest dimension. After the
failure the test goes on for ``post_failure`` x d of plate travel, then stops
(rigid fragments jammed between rigid plates cannot go on forever: LMGC90's
force grew without bound there).

Defaults from the study: C_n = 1e3 kPa, mu = 0.4.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lcpgrain.dynamics.model import Wall
from lcpgrain.dynamics.simulation import Simulation
from lcpgrain.geometry.grains import random_grain
from lcpgrain.scenes.build import grain_model, rest_on_largest_face

__all__ = ["CrushResult", "crush"]


@dataclass
class CrushResult:
    """Result of one crushing test (SI units).

    Attributes
    ----------
    F_R : float, N
        Peak force before the first large drop (nan if the grain did not fail).
    sigma_R : float, Pa
        F_R / d^2.
    d : float, m
    n_tetra, n_bonds : int
        Tetrahedra and bond faces of the grain.
    bonds_broken : int
        Bond faces broken (all 3 points) at the end.
    dS : float, m^2
        Crack area at the end (free surface 2 dS).
    E_rupt_ledger, E_fric, E_shock, W_ext, dK : float, J
        Cumulated ledger terms at the end.
    energy_at_failure : dict
        The same terms up to the step of F_R.
    failed : bool
    steps : int
    wall_s : float
    curve : dict
        Arrays t (s), displacement (m), force (N), broken_faces per step.
    fragments : int
    """

    F_R: float
    sigma_R: float
    d: float
    n_tetra: int
    n_bonds: int
    bonds_broken: int
    dS: float
    E_rupt_ledger: float
    E_fric: float
    E_shock: float
    W_ext: float
    dK: float
    energy_at_failure: dict
    failed: bool
    steps: int
    wall_s: float
    fragments: int
    ledger_closure: float
    curve: dict = field(default_factory=dict, repr=False)

    def scalars(self) -> dict:
        """The scalar results (for JSON)."""
        out = {k: getattr(self, k) for k in ("F_R", "sigma_R", "d", "n_tetra", "n_bonds", "bonds_broken", "dS",
                                             "E_rupt_ledger", "E_fric", "E_shock", "W_ext", "dK", "failed",
                                             "steps", "wall_s", "fragments", "ledger_closure")}
        out["energy_at_failure"] = self.energy_at_failure
        return out


def crush(size: float = 0.04, seed: int = 0, cohesion: float = 1e6, friction: float = 0.4,
          velocity: float = 0.05, dt: float = 2e-5, tol: float = 1e-8, n_vertices: int = 8, split: str = "star",
          subgrain_size: float | None = None, drop: float = 0.5, post_failure: float = 0.01,
          max_travel: float = 0.1, solver: str = "auto", progress: bool = False, grain=None,
          machine_stiffness: float = 1e6, plate_mass: float = 0.1) -> CrushResult:
    """Crush one grain (see module docstring).

    Parameters
    ----------
    size : float, m
        Largest dimension d of the grain.
    seed : int
        Seed of the grain's shape.
    cohesion : float, Pa
        Normal cohesion C_n (tangential cohesion friction x C_n).
    friction : float
        mu, between tetrahedra and with the plates.
    velocity : float, m/s
        Speed of the upper plate.
    dt : float, s
    tol : float
        Solver tolerance (Siconos error).
    n_vertices, split, subgrain_size
        Grain shape and split (:func:`lcpgrain.geometry.grains.random_grain`).
    drop : float
        Failure = the force falls below drop x its running peak.
    post_failure : float
        Plate travel after the failure, in units of d.
    max_travel : float
        Stop after this travel (units of d) if the grain has not failed.
    grain : Grain, optional
        Use this grain instead of drawing one.
    machine_stiffness : float, N/m
        Stiffness of the spring driving the upper plate (load rate k v).
    plate_mass : float, kg
    """
    t0 = time.perf_counter()
    g = grain if grain is not None else random_grain(seed, d=size, n_vertices=n_vertices, split=split,
                                                     subgrain_size=subgrain_size)
    g = rest_on_largest_face(g)
    d = g.d
    top = float(g.hull.vertices[:, 2].max())
    gap0 = 2e-3 * d
    walls = [Wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="lower plate"),
             Wall((0.0, 0.0, top + gap0), (0.0, 0.0, -1.0), mode="force", velocity=(0.0, 0.0, -velocity),
                  mass=plate_mass, stiffness=machine_stiffness,
                  damping=np.sqrt(machine_stiffness * plate_mass), name="upper plate")]
    if dt >= 2.0 * np.sqrt(plate_mass / machine_stiffness):
        raise ValueError(f"dt = {dt} s is too large for the machine spring: keep dt < 2 sqrt(m/k) = "
                         f"{2.0 * np.sqrt(plate_mass / machine_stiffness):.3g} s")
    model, info = grain_model([g], True, walls=walls, C_n=cohesion, mu=friction, dt=dt, solver=solver, tol=tol)
    sim = Simulation(model, keep_history=False)
    B = model.bonds
    ts, disp, force, broken = [], [], [], []
    state = {"peak": 0.0, "peak_step": -1, "failed_at": None, "energy_peak": None}
    stop_travel = max_travel * d

    def cb(s, rep):
        F = float(rep.wall_impulse[1, 2] / dt)  # the grain pushes the upper plate up (+z)
        u = float(walls[1].point[2] - s.state.wall_point[1, 2])
        ts.append(s.state.t)
        disp.append(u)
        force.append(F)
        broken.append(int(B.broken_faces(s.state.bond_state).sum()))
        if state["failed_at"] is None:
            if F > state["peak"]:
                state["peak"], state["peak_step"] = F, len(force) - 1
                state["energy_peak"] = s.ledger.total.as_dict()
            elif state["peak"] > 0 and F < drop * state["peak"] and broken[-1] > 0:
                state["failed_at"] = u
        if state["failed_at"] is not None and u >= state["failed_at"] + post_failure * d:
            return True
        return u >= stop_travel + gap0

    n_max = int(np.ceil((stop_travel + gap0) / (velocity * dt))) + 1
    sim.run(n_max, callback=cb, progress=progress, desc=f"crush d={d * 100:.1f} cm")
    failed = state["failed_at"] is not None
    F_R = state["peak"] if failed else float("nan")
    led = sim.ledger.total
    bs = sim.state.bond_state
    nfrag, _ = B.fragments(bs)
    return CrushResult(F_R=F_R, sigma_R=F_R / d ** 2 if failed else float("nan"), d=d, n_tetra=info.n_tetra,
                       n_bonds=info.n_bonds, bonds_broken=int(B.broken_faces(bs).sum()), dS=B.dS(bs),
                       E_rupt_ledger=led.E_rupt, E_fric=led.E_fric, E_shock=led.E_shock, W_ext=led.W_ext,
                       dK=led.dK, energy_at_failure=state["energy_peak"] or {}, failed=failed, steps=sim.state.step,
                       wall_s=time.perf_counter() - t0, fragments=int(nfrag),
                       ledger_closure=abs(led.E_drift + led.W_gyro + led.W_stab) / max(led.scale, 1e-300),
                       curve={"t": np.array(ts), "displacement": np.array(disp), "force": np.array(force),
                              "broken_faces": np.array(broken)})
