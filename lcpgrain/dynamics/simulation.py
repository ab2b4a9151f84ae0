"""The orchestrator: a Simulation chains detect -> assemble -> solve -> update -> ledger.

    sim = Simulation(model)            # state at t = 0
    sim.run(1000, progress=True)       # steps, with a tqdm bar
    sim.ledger.total                   # cumulated energy terms (J)
    sim.times                          # cumulated wall time per stage (s)

Steps can be dumped to FCLIB files (``dump_dir``, ``dump_every``) so that the
problems the simulator solves join the cross-check and the Siconos benchmark.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lcpgrain.dynamics.energy import Ledger
from lcpgrain.dynamics.model import Model, State, initial_state
from lcpgrain.dynamics.step import StepReport, step

__all__ = ["Simulation"]


class Simulation:
    """A model, its current state, the energy ledger and stage timings.

    Parameters
    ----------
    model : Model
    state : State, optional
        Initial state (the model's reference pose at rest when omitted).
    keep_history : bool
        Keep one ledger row per step.
    dump_dir : path, optional
        Write the contact problem of every ``dump_every``-th step with contacts as
        ``step_<k>.hdf5`` (FCLIB local form, with the solution).
    """

    def __init__(self, model: Model, state: State | None = None, *, keep_history: bool = True,
                 dump_dir=None, dump_every: int = 1):
        self.model = model
        self.state = initial_state(model) if state is None else state
        self.ledger = Ledger(keep_history=keep_history)
        self.times = {"detect": 0.0, "assemble": 0.0, "solve": 0.0, "update": 0.0, "ledger": 0.0}
        self.solver_calls = 0
        self.steps_not_converged = 0
        self.last: StepReport | None = None
        self.dump_dir = None if dump_dir is None else Path(dump_dir)
        self.dump_every = int(dump_every)
        self.max_active = 0
        if self.dump_dir is not None:
            self.dump_dir.mkdir(parents=True, exist_ok=True)

    def step(self) -> StepReport:
        """One step; updates state, ledger and timings; returns the report."""
        dump = self.dump_dir is not None and (self.state.step % self.dump_every == 0)
        new, rep = step(self.model, self.state, keep_problem=dump)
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

    def run(self, n_steps: int, callback=None, progress: bool = False, desc: str = "steps") -> "Simulation":
        """Run ``n_steps`` steps; ``callback(sim, report)`` after each (return True to stop)."""
        it = range(int(n_steps))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=int(n_steps), desc=desc, unit="step", dynamic_ncols=True)
        try:
            for _ in it:
                rep = self.step()
                if bar is not None:
                    bar.update(1)
                    if self.state.step % 20 == 0:
                        bar.set_postfix(contacts=rep.n_active, drift=f"{self.ledger.total.E_drift:.1e}")
                if callback is not None and callback(self, rep):
                    break
        finally:
            if bar is not None:
                bar.close()
        return self

    def summary(self) -> dict:
        """Cumulated ledger terms, steps, solver calls and stage times."""
        return {"steps": self.state.step, "t": self.state.t, "solver_calls": self.solver_calls,
                "steps_not_converged": self.steps_not_converged, "max_active": self.max_active,
                "ledger": self.ledger.total.as_dict(), "ledger_closure": self.ledger.closure(),
                "times": dict(self.times)}
