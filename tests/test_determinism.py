"""Determinism: the same seed and inputs give bit-identical results in separate processes.

A child process (a fixed PYTHONHASHSEED, this one has a random one, so that no result may
depend on the order of a set or dict of str) runs the breakable-grain scene of
tests/_fault_scene.py for 40 steps and solves generated problems with nsgs, newton and auto;
it prints SHA-256 digests of every result array (state, bond status, ledger; r, u,
iterations, error bits), which must equal this process's own (and, marked slow, a second
child's with another hash seed). Checked by hand: NUMBA_NUM_THREADS=2 gives the same digests.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from _fault_scene import scene, sim_digests, solve_digests
from lcpgrain.dynamics.simulation import Simulation

REPO = Path(__file__).resolve().parents[1]
SCRIPT = str(REPO / "tests" / "_fault_scene.py")
STEPS = 40


def _digests(mode: str, *args: str, hashseed: str, threads: str = "1") -> dict:
    env = dict(os.environ)
    env.update(PYTHONPATH=str(REPO) + os.pathsep + env.get("PYTHONPATH", ""), NUMBA_NUM_THREADS=threads,
               OMP_NUM_THREADS="1", PYTHONHASHSEED=hashseed)
    res = subprocess.run([sys.executable, SCRIPT, mode, *args], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _differ(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


@pytest.fixture(scope="module")
def child():
    """Digests from a child process with a fixed hash seed (this process has its own, random)."""
    return _digests("all", str(STEPS), hashseed="12345")


@pytest.fixture(scope="module")
def sim_here():
    model, st = scene()
    return Simulation(model, st).run(STEPS)


@pytest.fixture(scope="module")
def engine_here(sim_here):
    return sim_digests(sim_here)


def test_engine_run_with_breakable_grains_is_bit_identical_across_processes(child, sim_here, engine_here):
    assert _differ(child["engine"], engine_here) == []
    assert sim_here.solver_calls == STEPS                  # a solver call at every step
    assert not sim_here.state.bond_state.intact.all()      # and bonds broke during the run


def test_solves_of_a_generated_problem_are_bit_identical_across_processes(child):
    here = solve_digests()
    assert _differ(child["solve"], here) == []
    assert all(v[3] == "converged" for k, v in here.items() if k != "granular/W")


@pytest.mark.slow
def test_two_children_with_other_hash_seeds_agree(child):
    other = _digests("all", str(STEPS), hashseed="0")
    assert _differ(other["engine"], child["engine"]) == [] and _differ(other["solve"], child["solve"]) == []


def test_digests_see_a_one_ulp_change(sim_here, engine_here):
    """The comparison can fail: one ulp on one coordinate changes the digest."""
    import copy

    import numpy as np

    sim = copy.copy(sim_here)
    sim.state = sim_here.state.copy()
    sim.state.x[3, 1] = np.nextafter(sim.state.x[3, 1], np.inf)
    assert _differ(sim_digests(sim), engine_here) == ["x"]
