"""The oedometric loading: a top plate driven through the machine spring, the curves recorded per step."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lcpgrain.dynamics.bonds import HOLD_FACTOR
from lcpgrain.dynamics.model import Wall, spring_step_limit
from lcpgrain.dynamics.simulation import Simulation, overlap_depths
from lcpgrain.io.atomic import atomic_hdf5
from lcpgrain.scenes.build import grain_model
from lcpgrain.scenes.oedometer.sample import OedometerError, OedometerSample, box_walls
from lcpgrain.solvers.condensed import CondensationCache

__all__ = ["RESULT_SCHEMA", "I_QUASI_STATIC", "MAX_STRESS", "OVERLAP_WARN", "SERVO_TIME", "OedometerResult", "loading_model", "oedometer", "save_result"]

RESULT_SCHEMA = "lcpgrain.oedometer/1"


@dataclass
class OedometerResult:
    """An oedometric test (SI units); ``curves`` holds one row per record.

    curves keys: t (s), travel (m), strain, sigma_v (Pa), e, W_ext (J, plate work
    sum R_sup du), E_rupt, E_fric, E_shock, E_bond, dK (J, cumulated ledger), dS (m^2),
    bonds_broken, inertial_number, contacts, drive_velocity (m/s, the plate drive's far end),
    overlap (the deepest interpenetration of the step's contacts over the pair's smaller
    bounding radius: rigid grains keep it near the solver's drift, far below
    :data:`OVERLAP_WARN`). ``scalars()["overlap_max"]`` is its largest value.
    """

    n_grains: int
    n_bodies: int
    n_breakable: int
    e0: float
    curves: dict
    summary: dict
    fragments_before: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fragments_after: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def scalars(self) -> dict:
        c = self.curves
        return {"n_grains": self.n_grains, "n_bodies": self.n_bodies, "e0": self.e0,
                "e_final": float(c["e"][-1]) if len(c["e"]) else self.e0,
                "sigma_v_max": float(np.max(c["sigma_v"])) if len(c["sigma_v"]) else 0.0,
                "W_ext": float(c["W_ext"][-1]) if len(c["W_ext"]) else 0.0,
                "E_rupt_ledger": float(c["E_rupt"][-1]) if len(c["E_rupt"]) else 0.0,
                "dS": float(c["dS"][-1]) if len(c["dS"]) else 0.0,
                "bonds_broken": int(c["bonds_broken"][-1]) if len(c["bonds_broken"]) else 0,
                "inertial_number_max": _imax(c), "quasi_static_above": _quasi_static_above(c),
                "overlap_max": (float(np.nanmax(c["overlap"])) if "overlap" in c and np.isfinite(c["overlap"]).any()
                                else float("nan")),
                **self.summary}


def _imax(c) -> float:
    """Largest inertial number over the records with sigma_v >= 1 % of its maximum (I is unbounded as sigma_v -> 0)."""
    sig, I = np.asarray(c["sigma_v"]), np.asarray(c["inertial_number"])
    if not sig.size or not np.isfinite(I).any():
        return float("nan")
    ok = np.isfinite(I) & (sig >= 0.01 * sig.max())
    return float(I[ok].max()) if ok.any() else float("nan")


#: the inertial number below which a test is quasi-static (GDR MiDi 2004)
I_QUASI_STATIC = 1e-3

#: s, the time constant of the inertial-number servo (stress average, largest speed rise)
SERVO_TIME = 0.02

#: Pa, the default stress stop: above the stresses the study's curves reach
MAX_STRESS = 1e7

#: the interpenetration (depth / the pair's smaller bounding radius) above which a run's
#: results are not those of rigid grains: the CLI warns (the solver's tolerance or dt too loose)
OVERLAP_WARN = 0.05


def _overlap(model, contacts) -> float:
    """The deepest interpenetration of the step's contacts (:func:`overlap_depths`); 0 when none
    overlaps."""
    if contacts is None or len(contacts.gap) == 0:
        return 0.0
    return float(max(0.0, np.max(overlap_depths(model, contacts))))


def _quasi_static_above(c) -> float:
    """The largest sigma_v (Pa) of a record with I > :data:`I_QUASI_STATIC` (0 when there is none).

    Above it the test is quasi-static. I = strain rate d sqrt(rho / sigma_v) is large
    where the loose packing carries almost no stress (before it jams), whatever the
    drive speed: I scales as v / sqrt(sigma_v), so halving v divides this stress by 4.
    """
    sig, I = np.asarray(c["sigma_v"]), np.asarray(c["inertial_number"])
    big = np.isfinite(I) & (I > I_QUASI_STATIC)
    return float(sig[big].max()) if big.any() else 0.0


def _fragment_sizes(model, bonds, bstate, info) -> np.ndarray:
    """Equivalent-sphere diameters (m) of the fragments (or of the unbreakable grains)."""
    vol = np.asarray(model.shapes.volume, dtype=float)
    if bonds is None:
        lab = info.body_grain
    else:
        _, lab = bonds.fragments(bstate)  # labels every body (an unbreakable grain is its own fragment)
    v = np.bincount(lab, weights=vol)
    v = v[v > 0]
    return np.cbrt(6.0 * v / np.pi)


def loading_model(sample: OedometerSample, flags, *, velocity: float, dt: float, tol: float, solver: str,
                  C_n: float, mu: float, mu_wall: float, stress: float | None, machine_stiffness: float,
                  plate_mass: float, bond_modulus: float | None = None, hold=None, hold_factor: float = HOLD_FACTOR,
                  plate_spring: str = "explicit", overlap_correction: float = 0.0):
    """(model, grain bodies, index of the top plate) of the loading (see :func:`oedometer`).

    The box's floor and sides, and the top plate at the sample's height: driven
    at ``velocity`` through a critically damped spring of ``machine_stiffness``
    (treated as ``plate_spring`` says: :class:`lcpgrain.dynamics.model.Wall`'s ``spring``),
    or pushed by the constant force ``stress`` x A when ``stress`` is given.
    """
    H0 = sample.height
    if stress is None:
        plate = Wall((0.0, 0.0, H0), (0.0, 0.0, -1.0), mode="force", velocity=(0.0, 0.0, -velocity),
                     mass=plate_mass, stiffness=machine_stiffness,
                     damping=2.0 * np.sqrt(machine_stiffness * plate_mass), spring=plate_spring, name="top plate")
    else:
        plate = Wall((0.0, 0.0, H0), (0.0, 0.0, -1.0), mode="force", force=stress * sample.box[0] * sample.box[1],
                     mass=plate_mass, name="top plate")
    walls = box_walls(sample.box) + [plate]
    model, info = grain_model(sample.grains, flags, walls=walls, C_n=C_n, mu=mu, mu_wall=mu_wall, dt=dt,
                              solver=solver, tol=tol,
                              bond_modulus=float("inf") if bond_modulus is None else float(bond_modulus),
                              hold=hold, hold_factor=hold_factor)
    if overlap_correction:
        model = model.replace(overlap_correction=float(overlap_correction))
    return model, info, len(walls) - 1


def oedometer(sample: OedometerSample, breakable=True, *, strain: float = 0.2, velocity: float = 0.01,
              dt: float = 2e-4, tol: float = 1e-6, solver: str = "auto", C_n: float = 1e6, mu: float = 0.4,
              mu_wall: float = 0.0, stress: float | None = None, machine_stiffness: float = 1e7,
              plate_mass: float = 1.0, record_every: int = 10, max_steps: int | None = None,
              progress: bool = False, checkpoint=None, checkpoint_every: int = 1000,
              resume: bool = False, bond_modulus: float | None = None, hold=None,
              hold_factor: float = HOLD_FACTOR, plate_spring: str = "explicit", drive: str = "constant",
              inertial_number: float = I_QUASI_STATIC, max_velocity: float | None = None,
              servo_time: float = SERVO_TIME, max_stress: float | None = MAX_STRESS,
              factor_reuse: str = "exact", step_time_limit: float | None = None,
              overlap_correction: float = 0.0) -> OedometerResult:
    """Compress the sample to ``strain`` (:mod:`lcpgrain.scenes.oedometer`: the loading and its records).

    Parameters
    ----------
    sample : OedometerSample
    breakable : bool or (n,) bool
        Per grain: tetrahedra and bonds (True) or one rigid body (False).
    strain : float
        Final vertical strain (plate travel / initial height): the strain stop.
    velocity : float, m/s
        Drive speed (strain control), default 0.01 m/s: quasi-static once the packing
        jams (result scalar ``quasi_static_above``; docs/tuning.md, "Scenes"); the
        least speed of the ``"inertial"`` drive.
    dt : float, s
    tol : float
        Solver tolerance (Siconos error), default 1e-6; 1e-4 for full-size samples
        (why: docs/tuning.md, "Oedometer").
    solver : str
    C_n : float, Pa
        Normal cohesion of the bonds (tangential mu C_n).
    mu, mu_wall : float
        Friction between grains (and inside bonds); with the walls and plates.
    stress : float, Pa, optional
        Stress control: constant plate force stress x A instead of the drive.
    machine_stiffness : float, N/m
    plate_mass : float, kg
    record_every : int
        Steps between records.
    max_steps : int, optional
        Stop after this many loading steps (a partial run).
    checkpoint : path, optional
        Checkpoint file written every ``checkpoint_every`` steps and when the run ends
        or is stopped (SIGINT, SIGTERM: the result's ``summary["interrupted"]``); with
        ``resume`` the run continues from it (a finished run's checkpoint gives the
        finished result).
    bond_modulus : float, Pa, optional
        None or inf (default): the study's rigid bonds; finite: elastic bonds
        (:meth:`lcpgrain.dynamics.bonds.BondTable.compliance`), as in the crushing test.
    hold : bool or (n,) bool, optional
        Per breakable grain: its bonds never break (the paired control of the Gamma
        protocol, :func:`gamma`; :attr:`lcpgrain.dynamics.bonds.BondTable.hold`).
    hold_factor : float
        The factor on a held point's cohesion at each raise
        (:attr:`lcpgrain.dynamics.bonds.BondTable.hold_factor`).
    plate_spring : {"explicit", "implicit"}
        The machine spring in the step (:class:`lcpgrain.dynamics.model.Wall`'s ``spring``):
        "explicit" (default) needs dt < sqrt(plate_mass / machine_stiffness); "implicit"
        puts it in the plate's iteration mass, with no limit on dt.
    drive : {"constant", "inertial"}
        The spring's far end at ``velocity`` throughout (default), or at the speed that
        holds the inertial number I = (V / z) d sqrt(rho / sigma_v) at ``inertial_number``
        (a servo on sigma_v averaged over ``servo_time``; the speed between ``velocity``
        and ``max_velocity``, rising at most by a factor 1 + dt / ``servo_time`` a step,
        about e per ``servo_time``): faster once the sample carries load (GDR MiDi 2004 for I).
    inertial_number : float
        The servo's bound on I, default :data:`I_QUASI_STATIC`.
    max_velocity : float, m/s, optional
        The servo's largest speed, default 100 ``velocity``.
    servo_time : float, s
        Default :data:`SERVO_TIME`.
    max_stress : float, Pa, optional
        The stress stop: the run ends when sigma_v reaches it (default :data:`MAX_STRESS`;
        None: no stress stop). The result's ``summary["stop"]`` names the stop that ended it.
    factor_reuse : {"exact", "refine"}
        How the breakable form's condensation reuses a fragment's factorisation from one
        step to the next (:class:`lcpgrain.solvers.condensed.CondensationCache`): while its
        W_FF is unchanged to 1e-13 (default), or while it is within 1e-7 with every solve
        refined against the true W_FF (``rtol="refine"``: the same condensed problem,
        fragments rigid to rounding; fewer factorisations).
    step_time_limit : float, s, optional
        Wall-time cap of each step's solve (:func:`lcpgrain.solve`'s ``time_limit``;
        with ``solver="auto"`` a cap only, ``spend_budget=False``: NSGS and one fallback
        within it, no restarts): a step that reaches it ends not converged at its best
        iterate (counted in ``summary["steps_time_limited"]``). None (default): no limit. Where a step hits
        it the run depends on the machine's speed and load (not reproducible from there
        on); without it a jammed step can take hours.
    overlap_correction : float
        :attr:`lcpgrain.dynamics.model.Model.overlap_correction`: the fraction of the
        grains' overlaps removed per step by a position correction (default 0: none).

    Notes
    -----
    Two checks that the run is one of rigid grains: ``scalars()["overlap_max"]``, the
    deepest interpenetration met (:data:`OVERLAP_WARN`), and ``summary["shock_gain_J"]``,
    minus Moreau's shock term sum r . (u+ - u-) / 2 summed over the
    ``summary["shock_gain_steps"]`` steps where it is negative (J). The term is >= 0 when
    every contact of the step approaches or rests and the solve is exact; contacts that
    enter the index set while opening (an overlap: predicted gap <= 0 with u-_n > 0) and
    inexact solves make it negative. The ledger's closure does not show either (it books
    the terms as they are). Both are measured, not enforced.
    """
    if not (0 < strain < 1):
        raise OedometerError(f"strain must be in (0, 1), got {strain!r}")
    for name, v in (("velocity", velocity), ("dt", dt), ("tol", tol), ("C_n", C_n), ("plate_mass", plate_mass),
                    ("machine_stiffness", machine_stiffness)):
        if not (np.isfinite(v) and v > 0):
            raise OedometerError(f"{name} must be finite and > 0, got {v!r}")
    if plate_spring not in ("explicit", "implicit"):
        raise OedometerError(f"plate_spring must be 'explicit' or 'implicit', got {plate_spring!r}")
    if drive not in ("constant", "inertial"):
        raise OedometerError(f"drive must be 'constant' or 'inertial', got {drive!r}")
    v_cap = 100.0 * velocity if max_velocity is None else max_velocity
    for name, v in (("inertial_number", inertial_number), ("servo_time", servo_time), ("max_velocity", v_cap)):
        if not (np.isfinite(v) and v > 0):
            raise OedometerError(f"{name} must be finite and > 0, got {v!r}")
    if v_cap < velocity:
        raise OedometerError(f"max_velocity ({v_cap!r} m/s) must be >= velocity ({velocity!r} m/s)")
    if step_time_limit is not None and not (np.isfinite(step_time_limit) and step_time_limit > 0):
        raise OedometerError(f"step_time_limit must be finite and > 0 or None, got {step_time_limit!r}")
    if factor_reuse not in ("exact", "refine"):
        raise OedometerError(f"factor_reuse must be 'exact' or 'refine', got {factor_reuse!r}")
    if max_stress is not None and not (np.isfinite(max_stress) and max_stress > 0):
        raise OedometerError(f"max_stress must be finite and > 0 or None, got {max_stress!r}")
    if drive == "inertial" and stress is not None:
        raise OedometerError("drive='inertial' needs the strain control (leave out stress)")
    lim = spring_step_limit(machine_stiffness, plate_mass, 2.0 * np.sqrt(machine_stiffness * plate_mass))
    if stress is None and plate_spring == "explicit" and dt >= lim:
        raise OedometerError(f"dt = {dt} s is too large for the machine spring (critically damped, explicit): "
                             f"keep dt < sqrt(m/k) = {lim:.3g} s, or use plate_spring='implicit'")
    t0 = time.perf_counter()
    lx, ly = sample.box
    A = lx * ly
    H0 = sample.height
    flags = np.broadcast_to(np.asarray(breakable, dtype=bool), (sample.n_grains,)).copy()
    if stress is not None and not (np.isfinite(stress) and stress > 0):
        raise OedometerError(f"stress must be finite and > 0, got {stress!r}")
    model, info, kp = loading_model(sample, flags, velocity=velocity, dt=dt, tol=tol, solver=solver, C_n=C_n, mu=mu,
                                    mu_wall=mu_wall, stress=stress, machine_stiffness=machine_stiffness,
                                    plate_mass=plate_mass, bond_modulus=bond_modulus, hold=hold,
                                    hold_factor=hold_factor, plate_spring=plate_spring,
                                    overlap_correction=overlap_correction)
    keys = ("t", "travel", "strain", "sigma_v", "e", "W_ext", "E_rupt", "E_fric", "E_shock", "E_bond", "dK", "dS",
            "bonds_broken", "inertial_number", "contacts", "drive_velocity", "overlap")
    rec = {k: [] for k in keys}
    acc = {"W": 0.0, "s_prev": 0.0, "sig_avg": 0.0, "stress_stop": False, "t_load": 0.0, "t_run": 0.0,
           "limited": 0, "gain": 0.0, "gain_steps": 0}
    spec0 = f"constant, stop at {MAX_STRESS!r} Pa"        # the checkpoints that do not say
    spec = (f"inertial (I {inertial_number!r}, servo {servo_time!r} s, {velocity!r}..{v_cap!r} m/s)"
            if drive == "inertial" else "constant") + f", stop at {max_stress!r} Pa"
    cache = CondensationCache(rtol="refine") if factor_reuse == "refine" else True
    sopts = None if step_time_limit is None else {"time_limit": float(step_time_limit)}
    if sopts is not None and solver == "auto":
        sopts["spend_budget"] = False     # a cap, not a budget for restarts
    if resume and checkpoint is not None:
        sim = Simulation.resume(checkpoint, model, missing_ok=True, keep_history=False, condensation_cache=cache,
                                solver_options=sopts)
        ex = sim.checkpoint_extra or {}
        for k in keys:
            if f"curve_{k}" in ex:
                rec[k] = list(np.asarray(ex[f"curve_{k}"], dtype=float))
        for k in ("drive_velocity", "overlap"):     # a checkpoint without these records
            if len(rec[k]) < len(rec["t"]):
                rec[k] = [float("nan")] * (len(rec["t"]) - len(rec[k])) + rec[k]
        acc["W"] = float(ex.get("W_plate", 0.0))
        acc["s_prev"] = float(ex.get("s_prev", 0.0))
        acc["sig_avg"] = float(ex.get("sigma_avg", 0.0))
        acc["stress_stop"] = bool(ex.get("stress_stop", False))
        acc["t_load"] = float(ex.get("wall_loading_s", 0.0))
        acc["limited"] = int(ex.get("steps_time_limited", 0))
        # a checkpoint without the count: the gain so far is unknown
        acc["gain"] = float(ex["shock_gain"]) if "shock_gain" in ex else (float("nan") if ex else 0.0)
        acc["gain_steps"] = int(ex.get("shock_gain_steps", 0))
        if ex and str(ex.get("drive_spec", spec0)) != spec:     # ex is empty on a fresh start
            raise OedometerError(f"{checkpoint}: written by a run with drive {ex.get('drive_spec', spec0)}, "
                                 f"resumed with {spec}")
    else:
        sim = Simulation(model, keep_history=False, condensation_cache=cache, solver_options=sopts)
    B = model.bonds
    d_mean = float(np.mean(sample.d))
    rho = float(np.mean([g.hull.density for g in sample.grains]))
    target = strain * H0
    n_max = int(np.ceil(target / (velocity * dt) * 1.5)) + 10 if stress is None else int(max_steps or 10 ** 6)
    if max_steps is not None:
        n_max = min(n_max, int(max_steps))
    frag_before = _fragment_sizes(model, B, None if B is None else B.initial_state(), info)

    def loading_s() -> float:
        """The loading's wall time so far (s): the resumed run's, plus this call's."""
        return acc["t_load"] + time.perf_counter() - acc["t_run"]

    grow = 1.0 + dt / servo_time         # the speed's largest rise per step, about e per servo_time
    avg = 1.0 / grow                     # the stress average's memory per step (no libm: same bits anywhere)

    def cb(s, rep):
        if rep.solver is not None and rep.solver["status"] == "time_limit":
            acc["limited"] += 1
        if rep.energy.E_shock < 0.0:      # Moreau's shock term is >= 0 for an exact solve
            acc["gain"] -= rep.energy.E_shock
            acc["gain_steps"] += 1
        F = float(rep.wall_impulse[kp, 2] / dt)  # grains push the plate up (+z)
        z = float(s.state.wall_point[kp, 2])
        travel = H0 - z
        acc["W"] += F * (travel - acc["s_prev"])
        acc["s_prev"] = travel
        done = travel >= target
        if max_stress is not None and F / A >= max_stress and not done:
            acc["stress_stop"] = done = True
        if drive == "inertial":
            acc["sig_avg"] = avg * acc["sig_avg"] + (1.0 - avg) * max(F / A, 0.0)
            v_now = float(s.state.drive(model.walls)[kp, 0])     # along the plate's normal (down)
            v_want = inertial_number * z * np.sqrt(acc["sig_avg"] / rho) / d_mean
            s.set_drive_speed(kp, float(np.clip(v_want, velocity, min(v_cap, v_now * grow))))
        if s.state.step % record_every == 0 or done or s.state.step >= n_max:
            led = s.ledger.total
            sig = F / A
            vz = -float(s.state.wall_velocity[kp, 2])
            I = abs(vz) / max(z, 1e-12) * d_mean * np.sqrt(rho / sig) if sig > 0 else float("nan")
            rec["t"].append(s.state.t)
            rec["travel"].append(travel)
            rec["strain"].append(travel / H0)
            rec["sigma_v"].append(sig)
            rec["e"].append(A * z / sample.solid_volume - 1.0)
            rec["W_ext"].append(acc["W"])
            rec["E_rupt"].append(led.E_rupt)
            rec["E_fric"].append(led.E_fric)
            rec["E_shock"].append(led.E_shock)
            rec["E_bond"].append(led.E_bond)
            rec["dK"].append(led.dK)
            rec["dS"].append(B.dS(s.state.bond_state) if B is not None else 0.0)
            rec["bonds_broken"].append(int(B.broken_faces(s.state.bond_state).sum()) if B is not None else 0)
            rec["inertial_number"].append(I)
            rec["contacts"].append(rep.n_active)
            rec["drive_velocity"].append(float(s.state.drive(model.walls)[kp, 0]))
            rec["overlap"].append(_overlap(model, rep.contacts))
        return done

    def extra(s):
        out = {f"curve_{k}": np.asarray(v, dtype=float) for k, v in rec.items()}
        out["W_plate"] = acc["W"]
        out["s_prev"] = acc["s_prev"]
        if drive == "inertial":
            out["sigma_avg"] = acc["sig_avg"]
        if acc["stress_stop"]:
            out["stress_stop"] = 1
        out["drive_spec"] = spec
        out["steps_time_limited"] = acc["limited"]
        out["shock_gain"] = acc["gain"]
        out["shock_gain_steps"] = acc["gain_steps"]
        out["wall_loading_s"] = loading_s()
        return out

    # a checkpoint at the target strain (a finished run) resumes to the same result: no step more
    at_target = sim.state.step > 0 and (acc["s_prev"] >= target or acc["stress_stop"])
    n_left = 0 if at_target else max(0, n_max - sim.state.step)
    ck = {} if checkpoint is None else {"checkpoint": checkpoint, "checkpoint_every": checkpoint_every,
                                        "checkpoint_extra": extra}
    acc["t_run"] = time.perf_counter()
    sim.run(n_left, callback=cb, progress=progress, desc=f"oedometer {'breakable' if flags.any() else 'rigid'}",
            **ck)
    t_load = loading_s()
    led = sim.ledger.total
    curves = {k: np.asarray(v, dtype=float) for k, v in rec.items()}
    I = curves["inertial_number"]
    summary = {"steps": sim.state.step, "wall_s": time.perf_counter() - t0,
               "ledger_closure": abs(led.E_drift + led.W_gyro + led.W_stab) / max(led.scale, 1e-300),
               "steps_not_converged": sim.steps_not_converged, "solver_calls": sim.solver_calls,
               "times": dict(sim.times), "n_breakable": int(flags.sum()),
               "inertial_number_median": float(np.nanmedian(I)) if np.isfinite(I).any() else float("nan"),
               "interrupted": bool(sim.interrupted),
               "bond_points_broken": 0 if B is None else int((~sim.state.bond_state.intact).sum()),
               "hold_scale_max": (1.0 if B is None or sim.state.bond_state.scale is None
                                  else float(sim.state.bond_state.scale.max())),
               "reached_strain": bool(len(curves["strain"]) and curves["strain"][-1] >= strain * (1 - 1e-9)),
               "dt": dt, "drive": drive, "factor_reuse": factor_reuse, "wall_loading_s": t_load,
               "factorisations": {} if sim.solver_cache is None else dict(sim.solver_cache.stats),
               "steps_time_limited": acc["limited"], "shock_gain_J": acc["gain"],
               "shock_gain_steps": acc["gain_steps"]}
    summary["stop"] = ("interrupted" if sim.interrupted else "strain" if summary["reached_strain"]
                       else "stress" if acc["stress_stop"] else "steps")
    frag_after = _fragment_sizes(model, B, None if B is None else sim.state.bond_state, info)
    return OedometerResult(sample.n_grains, model.n, int(flags.sum()), sample.e0, curves, summary, frag_before,
                           frag_after)


def save_result(results: dict, path, params: dict | None = None) -> Path:
    """Write named oedometer results (e.g. {"breakable": r1, "unbreakable": r2}) to HDF5 atomically.

    Schema :data:`RESULT_SCHEMA`: ``/`` attrs schema, params (JSON); one group per
    name with attrs = :meth:`OedometerResult.scalars` (times as JSON) and
    datasets ``curves/<key>`` and ``fragments_before``, ``fragments_after`` (m).
    """
    path = Path(path)
    with atomic_hdf5(path) as h:
        h.attrs["schema"] = RESULT_SCHEMA
        h.attrs["params"] = json.dumps(params or {}, default=float)
        for name, res in results.items():
            g = h.create_group(name)
            for k, v in res.scalars().items():
                g.attrs[k] = json.dumps(v, default=float) if isinstance(v, dict) else v
            for k, v in res.curves.items():
                g[f"curves/{k}"] = v
            g["fragments_before"] = res.fragments_before
            g["fragments_after"] = res.fragments_after
    return path
