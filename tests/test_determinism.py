"""Determinism: the same seed and inputs give bit-identical results in separate processes.

Two child processes (different PYTHONHASHSEED, so that no result may depend on the order
of a set or dict of str) each run the breakable-grain scene of tests/_fault_scene.py for
40 steps, and solve generated problems with nsgs, newton and auto; they print SHA-256
digests of every result array (state, bond status, ledger; r, u, iterations, error bits),
which must be equal, and equal to this process's own.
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
def children():
    """Digests from two child processes with different hash seeds."""
    return _digests("all", str(STEPS), hashseed="0"), _digests("all", str(STEPS), hashseed="12345")


@pytest.fixture(scope="module")
def sim_here():
    model, st = scene()
    return Simulation(model, st).run(STEPS)


@pytest.fixture(scope="module")
def engine_here(sim_here):
    return sim_digests(sim_here)


def test_engine_run_with_breakable_grains_is_bit_identical_across_processes(children, engine_here):
    a, b = (c["engine"] for c in children)
    assert _differ(a, b) == []
    assert _differ(a, engine_here) == []
    assert a["counters"][0] == STEPS                       # a solver call at every step


def test_solves_of_a_generated_problem_are_bit_identical_across_processes(children):
    a, b = (c["solve"] for c in children)
    assert _differ(a, b) == []
    assert _differ(a, solve_digests()) == []
    assert all(v[3] == "converged" for k, v in a.items() if k != "granular/W")


def test_digests_see_a_one_ulp_change(sim_here, engine_here):
    """The comparison can fail: one ulp on one coordinate changes the digest."""
    import copy

    import numpy as np

    sim = copy.copy(sim_here)
    sim.state = sim_here.state.copy()
    sim.state.x[3, 1] = np.nextafter(sim.state.x[3, 1], np.inf)
    assert _differ(sim_digests(sim), engine_here) == ["x"]
