"""The orchestrator: a Simulation chains detect -> assemble -> solve -> update -> ledger.

    sim = Simulation(model)            # state at t = 0 (checked: shapes, finite, no overlaps)
    sim.run(1000, progress=True)       # steps, with a tqdm bar
    sim.ledger.total                   # cumulated energy terms (J)
    sim.times                          # cumulated wall time per stage (s)

Steps can be dumped to FCLIB files (``dump_dir``, ``dump_every``) so that the
problems the simulator solves join the cross-check and the Siconos benchmark.

Checkpoints and resume (:mod:`lcpgrain.dynamics.checkpoint`)::

    sim.run(100_000, checkpoint="run.ckpt.h5", checkpoint_every=1000)   # killed, or Ctrl-C
    sim = Simulation.resume("run.ckpt.h5", model)                        # the same model
    sim.run(100_000 - sim.state.step, checkpoint="run.ckpt.h5", checkpoint_every=1000)

The resumed run ends bit-identical to the uninterrupted one. While a run with a
checkpoint goes on, SIGINT (Ctrl-C) and SIGTERM stop it cleanly: the step under
way is finished, the checkpoint written, and ``run`` returns with
``sim.interrupted`` True (a second signal acts as usual).
"""
from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np

from lcpgrain.dynamics.energy import Ledger
from lcpgrain.dynamics.model import Model, ModelError, State, initial_state, validate_state
from lcpgrain.dynamics.step import StepReport, step, wall_planes
from lcpgrain.interrupt import graceful_stop

__all__ = ["Simulation", "SimulationError", "check_overlaps", "overlap_depths"]


class SimulationError(ValueError):
    """A bad argument of a Simulation or of its run (step counts, checkpoint cadence)."""


def _count(name: str, value, *, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise SimulationError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise SimulationError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def overlap_depths(model: Model, contacts) -> np.ndarray:
    """(k,) each contact's overlap -gap over the pair's smaller bounding radius (a wall: the
    body's radius); negative for an open contact."""
    n = model.n
    rad = model.shapes.radius
    ra = rad[contacts.body_a]
    rb = np.where(contacts.body_b < n, rad[np.minimum(contacts.body_b, n - 1)], np.inf)
    return -contacts.gap / np.minimum(ra, rb)


def check_overlaps(model: Model, state: State, rel: float = 0.01) -> None:
    """Refuse an initial configuration where bodies overlap, or lie behind a wall.

    A contact point with gap < -rel x r (r the smaller bounding radius of the pair;
    the body's radius for a wall) means two bodies interpenetrate, or a wall (a plate)
    cuts through a body: a scene built wrong, that the first steps would "solve" by an
    explosion. Touching bodies (gap 0, bonded tetrahedra) pass.

    Raises
    ------
    ModelError
        Naming the bodies (or the wall) and the depth.
    """
    from lcpgrain.dynamics.detection import detect

    if model.n == 0:
        return
    c = detect(model.shapes, state.x, state.R, model.alert, planes=wall_planes(model, state),
               pairs_exclude=model.exclude_pairs)
    if len(c) == 0:
        return
    n = model.n
    rad = model.shapes.radius
    depth = overlap_depths(model, c)
    k = int(np.argmax(depth))
    if depth[k] <= rel:
        return
    a, b = int(c.body_a[k]), int(c.body_b[k])
    if b >= n:
        w = model.walls[b - n]
        label = f"wall {b - n}" + (f" '{w.name}'" if w.name else "")
        raise ModelError(f"initial configuration: body {a} lies {-c.gap[k]:.3g} m behind {label} "
                         f"(more than {rel:g} of its radius {rad[a]:.3g} m): a wall or plate inside the sample? "
                         "(Simulation(..., check_overlap=None) accepts it)")
    raise ModelError(f"initial configuration: bodies {a} and {b} overlap by {-c.gap[k]:.3g} m (more than {rel:g} "
                     f"of the smaller radius {min(rad[a], rad[b]):.3g} m; Simulation(..., check_overlap=None) "
                     "accepts it)")


class Simulation:
    """A model, its current state, the energy ledger and stage timings.

    Parameters
    ----------
    model : Model
    state : State, optional
        Initial state (the model's reference pose at rest when omitted); checked
        against the model (:func:`validate_state`).
    keep_history : bool
        Keep one ledger row per step.
    dump_dir : path, optional
        Write the contact problem of every ``dump_every``-th step with contacts as
        ``step_<k>.hdf5`` (FCLIB local form, with the solution).
    dump_every : int
        >= 1.
    check_overlap : float or None
        Refuse an initial state whose bodies overlap (or lie behind a wall) by more
        than this fraction of their radius (:func:`check_overlaps`); None: no check.
    condensation_cache : bool or CondensationCache
        Keep a :class:`lcpgrain.solvers.condensed.CondensationCache` (attribute
        ``solver_cache``) from step to step for the rigid-fragment condensation of
        bonded steps (solvers "auto" and "condensed"): a fragment's factorisation is
        reused while its W_FF does not change. False: every step factorises afresh; a
        CondensationCache: that one (e.g. ``CondensationCache(rtol="refine")``).
        Not saved in checkpoints (a resumed run refactorises on its first step).
    solver_options : dict, optional
        Options of the model's solver method, passed to every step's solve (for
        example ``{"anderson": 0}`` for ``auto``); checked by the solver on the first
        step with contacts. Not saved in checkpoints.

    Attributes
    ----------
    interrupted : bool
        The last :meth:`run` was stopped by SIGINT or SIGTERM (see :meth:`run`).
    stop_reason : str or None
        "SIGINT", "SIGTERM", "callback" or None (ran all its steps).
    checkpoint_extra : dict
        The user data read with the checkpoint by :meth:`resume` (empty otherwise).

    Raises
    ------
    ModelError
        The state does not fit the model, or bodies overlap.
    SimulationError
        Bad ``dump_every``.
    """

    def __init__(self, model: Model, state: State | None = None, *, keep_history: bool = True,
                 dump_dir=None, dump_every: int = 1, check_overlap: float | None = 0.01,
                 condensation_cache: bool = True, solver_options: dict | None = None):
        if not isinstance(model, Model):
            raise ModelError(f"model must be a Model, got {type(model).__name__}")
        self.model = model
        self.state = initial_state(model) if state is None else state
        validate_state(model, self.state)
        if check_overlap is not None:
            if not (isinstance(check_overlap, (int, float)) and math.isfinite(check_overlap) and check_overlap >= 0):
                raise SimulationError(f"check_overlap must be a fraction >= 0 or None, got {check_overlap!r}")
            check_overlaps(model, self.state, float(check_overlap))
        self.ledger = Ledger(keep_history=keep_history)
        self.times = {"detect": 0.0, "assemble": 0.0, "solve": 0.0, "update": 0.0, "ledger": 0.0}
        self.solver_calls = 0
        self.steps_not_converged = 0
        self.last: StepReport | None = None
        self.dump_dir = None if dump_dir is None else Path(dump_dir)
        self.dump_every = _count("dump_every", dump_every, minimum=1)
        self.max_active = 0
        self.interrupted = False
        self.stop_reason: str | None = None
        self.checkpoint_extra: dict = {}
        self._fingerprint = None
        from lcpgrain.solvers.condensed import CondensationCache

        if not isinstance(condensation_cache, (bool, CondensationCache)):
            raise SimulationError(f"condensation_cache must be a bool or a CondensationCache, got "
                                  f"{condensation_cache!r}")
        if solver_options is not None and not (isinstance(solver_options, dict)
                                               and all(isinstance(k, str) for k in solver_options)):
            raise SimulationError(f"solver_options must be a dict of option names, got {solver_options!r}")
        self.solver_options = dict(solver_options or {})
        self.solver_cache = None
        if isinstance(condensation_cache, CondensationCache):
            self.solver_cache = condensation_cache
        elif condensation_cache:
            self.solver_cache = CondensationCache()
        if self.dump_dir is not None:
            self.dump_dir.mkdir(parents=True, exist_ok=True)

    def step(self) -> StepReport:
        """One step; updates state, ledger and timings; returns the report."""
        dump = self.dump_dir is not None and (self.state.step % self.dump_every == 0)
        new, rep = step(self.model, self.state, keep_problem=dump, solver_cache=self.solver_cache,
                        solver_options=self.solver_options or None)
        for k, v in rep.times.items():
            self.times[k] = self.times.get(k, 0.0) + v
        if rep.solver is not None:
            self.solver_calls += 1
            if not rep.solver["converged"]:
                self.steps_not_converged += 1
        self.max_active = max(self.max_active, rep.n_active)
        self.ledger.add(rep.energy, new.t, new.step)
        if dump and rep.problem is not None:
            from lcpgrain.io.fclib import write_problem

            write_problem(self.dump_dir / f"step_{self.state.step:07d}.hdf5", rep.problem,
                          solution={"r": rep.r.reshape(-1), "u": rep.u.reshape(-1)},
                          attrs={"method": rep.solver["method"], "error": rep.solver["error"],
                                 "error_q": rep.solver["error_q"], "iterations": rep.solver["iterations"],
                                 "wall_s": rep.solver["wall_s"], "t": self.state.t})
        self.state = new
        self.last = rep
        if not (np.all(np.isfinite(new.x)) and np.all(np.isfinite(new.v))):
            raise FloatingPointError(f"non-finite positions or velocities at step {new.step} (t = {new.t:.6g} s)")
        return rep

    def set_drive_speed(self, wall: int, speed: float) -> None:
        """Drive the far end of wall ``wall``'s spring at ``speed`` (m/s along its normal) from now on.

        For a servo (the oedometer's inertial-number drive); the far end's position is
        continuous and is kept in the state (:attr:`~lcpgrain.dynamics.model.State.wall_drive`),
        so checkpoints carry it.

        Raises
        ------
        SimulationError
            ``wall`` is not a force-driven wall with a spring or dashpot.
        """
        walls = self.model.walls
        if not (isinstance(wall, (int, np.integer)) and 0 <= wall < len(walls) and walls[wall].spring_driven):
            raise SimulationError(f"wall {wall!r} is not a force-driven wall with a spring or dashpot")
        self.state.set_drive_speed(walls, int(wall), speed)

    def run(self, n_steps: int, callback=None, progress: bool = False, desc: str = "steps", *,
            checkpoint=None, checkpoint_every: int | None = None, checkpoint_extra=None,
            handle_signals: bool | None = None) -> "Simulation":
        """Run ``n_steps`` steps; ``callback(sim, report)`` after each (return True to stop).

        Parameters
        ----------
        n_steps : int
            Steps to run (>= 0), counted from the current state.
        callback : callable, optional
            ``callback(sim, report)`` after each step; a true return value stops the run.
        progress : bool
            Show a tqdm bar.
        desc : str
            Label of the bar.
        checkpoint : path, optional
            Checkpoint file (:mod:`lcpgrain.dynamics.checkpoint`), written atomically
            every ``checkpoint_every`` steps (when ``state.step`` is a multiple of it,
            after the callback) and once more when the run ends (all steps done,
            stopped by the callback or by a signal). Its folder must exist.
        checkpoint_every : int, optional
            >= 1; None: only at the end.
        checkpoint_extra : callable, optional
            ``checkpoint_extra(sim) -> dict`` of arrays and scalars saved with each
            checkpoint (e.g. a force curve kept by the callback); :meth:`resume`
            returns it as ``sim.checkpoint_extra``.
        handle_signals : bool, optional
            Stop cleanly on SIGINT / SIGTERM (finish the step, write the checkpoint,
            return with ``self.interrupted`` True). Default: True when ``checkpoint``
            is given, else False (KeyboardInterrupt propagates as usual). Inside an
            enclosing :func:`lcpgrain.interrupt.graceful_stop` scope (the command line's)
            the run stops at its request whatever this is: the scope handles the signals.

        Returns
        -------
        Simulation
            ``self``.

        Raises
        ------
        SimulationError
            Bad step counts or cadence, ``checkpoint_every`` without ``checkpoint``.
        CheckpointError
            The checkpoint folder does not exist (checked before the first step), or a
            write failed (:class:`~lcpgrain.dynamics.checkpoint.CheckpointWriteError`;
            the previous checkpoint is left intact).
        """
        n = _count("n_steps", n_steps, minimum=0)
        if checkpoint_every is not None:
            checkpoint_every = _count("checkpoint_every", checkpoint_every, minimum=1)
            if checkpoint is None:
                raise SimulationError("checkpoint_every given without a checkpoint path")
        if checkpoint_extra is not None and not callable(checkpoint_extra):
            raise SimulationError(f"checkpoint_extra must be a callable sim -> dict, got "
                                  f"{type(checkpoint_extra).__name__}")
        if checkpoint is not None:
            from lcpgrain.dynamics.checkpoint import check_destination

            check_destination(checkpoint)
        if handle_signals is None:
            handle_signals = checkpoint is not None
        self.interrupted = False
        self.stop_reason = None
        saved_at = None
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, desc=desc, unit="step", dynamic_ncols=True)
        try:
            with graceful_stop(bool(handle_signals)) as stop:
                for _ in range(n):
                    if stop():
                        break
                    rep = self.step()
                    if bar is not None:
                        bar.update(1)
                        if self.state.step % 20 == 0:
                            bar.set_postfix(contacts=rep.n_active, drift=f"{self.ledger.total.E_drift:.1e}")
                    if callback is not None and callback(self, rep):
                        self.stop_reason = "callback"
                        break
                    if checkpoint_every is not None and self.state.step % checkpoint_every == 0:
                        self.save_checkpoint(checkpoint, extra=None if checkpoint_extra is None
                                             else checkpoint_extra(self))
                        saved_at = self.state.step
                if stop():
                    self.interrupted = True
                    self.stop_reason = stop()
                if checkpoint is not None and saved_at != self.state.step:
                    self.save_checkpoint(checkpoint, extra=None if checkpoint_extra is None
                                         else checkpoint_extra(self))
        finally:
            if bar is not None:
                bar.close()
        return self

    # ------------------------------------------------------------------ checkpoints
    def fingerprint(self) -> str:
        """Hex SHA-256 fingerprint of the model (:func:`~lcpgrain.dynamics.checkpoint.model_fingerprint`)."""
        return self._model_fingerprint()[0]

    def _model_fingerprint(self):
        if self._fingerprint is None:
            from lcpgrain.dynamics.checkpoint import model_fingerprint

            self._fingerprint = model_fingerprint(self.model)
        return self._fingerprint

    def save_checkpoint(self, path, extra: dict | None = None) -> Path:
        """Write the full state now, atomically, to ``path`` (see :mod:`lcpgrain.dynamics.checkpoint`).

        Parameters
        ----------
        path : str or os.PathLike
        extra : dict, optional
            User data (arrays, scalars, nested dicts) stored with it.

        Returns
        -------
        pathlib.Path

        Raises
        ------
        CheckpointError, CheckpointWriteError
        """
        from lcpgrain.dynamics.checkpoint import write_checkpoint

        counters = {"solver_calls": self.solver_calls, "steps_not_converged": self.steps_not_converged,
                    "max_active": self.max_active}
        return write_checkpoint(path, state=self.state, ledger=self.ledger, counters=counters,
                                times=self.times, fingerprint=self._model_fingerprint(), extra=extra)

    @classmethod
    def resume(cls, path, model: Model, *, missing_ok: bool = False, state: State | None = None,
               **kwargs) -> "Simulation":
        """A Simulation restored from a checkpoint written for ``model``.

        Parameters
        ----------
        path : str or os.PathLike
            The checkpoint file.
        model : Model
            The same model as the run that wrote it (same fingerprint: shapes,
            masses, walls, dt, solver settings, ...), rebuilt by the same code.
        missing_ok : bool
            When the file does not exist, start afresh: ``Simulation(model, state, **kwargs)``
            (for ``--resume`` runs that may or may not have started).
        state : State, optional
            Initial state when starting afresh (``missing_ok``); ignored otherwise.
        **kwargs
            ``dump_dir``, ``dump_every`` (``keep_history`` comes from the checkpoint),
            ``condensation_cache``, ``solver_options``: the checkpoint does not hold the
            solver options, so a resumed run gets those given here (give the same ones
            to continue the same run).

        Returns
        -------
        Simulation
            At the checkpoint's step, with its ledger, counters and timings;
            ``checkpoint_extra`` holds the user data saved with it.

        Raises
        ------
        CheckpointError
            Missing (unless ``missing_ok``), unreadable, truncated or corrupt file.
        CheckpointMismatch
            The checkpoint belongs to another scene.
        """
        from lcpgrain.dynamics.checkpoint import read_checkpoint

        if not isinstance(model, Model):
            raise ModelError(f"model must be a Model, got {type(model).__name__}")
        if missing_ok and not os.path.lexists(os.fspath(path)):
            return cls(model, state, **kwargs)
        ck = read_checkpoint(path, model)
        import lcpgrain

        if ck.lcpgrain_version and ck.lcpgrain_version != lcpgrain.__version__:
            warnings.warn(f"{ck.path}: written by lcpgrain {ck.lcpgrain_version}, resumed by "
                          f"{lcpgrain.__version__}: the run may not be bit-identical to an uninterrupted one",
                          stacklevel=2)
        kwargs.pop("keep_history", None)
        kwargs.pop("check_overlap", None)  # a mid-run state may hold the scheme's own small penetrations
        sim = cls(model, ck.state, keep_history=ck.keep_history, check_overlap=None, **kwargs)
        sim.ledger.total = ck.ledger_total
        sim.ledger.history = ck.history
        sim.solver_calls = int(ck.counters.get("solver_calls", 0))
        sim.steps_not_converged = int(ck.counters.get("steps_not_converged", 0))
        sim.max_active = int(ck.counters.get("max_active", 0))
        sim.times.update({k: float(v) for k, v in ck.times.items()})
        sim.checkpoint_extra = ck.extra
        sim._fingerprint = None
        return sim

    def summary(self) -> dict:
        """Cumulated ledger terms, steps, solver calls and stage times."""
        return {"steps": self.state.step, "t": self.state.t, "solver_calls": self.solver_calls,
                "steps_not_converged": self.steps_not_converged, "max_active": self.max_active,
                "ledger": self.ledger.total.as_dict(), "ledger_closure": self.ledger.closure(),
                "times": dict(self.times), "interrupted": self.interrupted}
