"""The stability suite (verification/stability.py) at its reduced size, with real expectations.

Every case runs at the --quick size: the scene with auto, nsgs and newton (the full
grid, clarabel and prox scenes included, is the slow test at the end), the kept
contact problem with every method. Known failures are marked ``xfail(strict=True)``
with the finding, so that they are reported and a fix shows up as XPASS.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import lcpgrain

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "verification"))
import stability as S  # noqa: E402

SCENE_METHODS = ("auto", "nsgs", "newton")
METHODS = [m for m in list(S.METHODS) + ["cvxpy"] if m in lcpgrain.methods()]

#: case -> why auto does not converge on the kept problem although another method does
#: (impact-100, where NSGS stalled at 1.6e-8 and Newton stopped at its cap, converges since
#: auto's NSGS has Anderson acceleration)
AUTO_KNOWN = {}
#: case -> why the ledger does not close on it
_C = ("the error is normalised by ||r + c e_n|| (lcpgrain.residual), so with a large cohesion impulse c the "
      "velocity residual left at the bonds is tol ||c||, and E_rupt = sum c (u_n + mu |u_t|) multiplies it by c again")
LEDGER_KNOWN = {"cohesion-1e12": _C + " (c = 7e3 N s: |E_drift| = 1e2-1e4 E_ref)",
                "dt-1e-2": _C + " (c = 0.7 N s at h = 1e-2 s: |E_drift| ~ 3e-5 E_ref on a grain at rest)",
                "impact-100": "auto converges on every step since its NSGS has Anderson acceleration, and the "
                              "ledger closes only to 1.2e-4 of the step's scale (2.0e-4 with the plain sweep in "
                              "the same window); before, one step ended at max_iter and the case was skipped. "
                              "Cause not established (the target is a bonded grain: possibly the tol ||c|| "
                              "residual above). Since NSGS sweeps in the body form (the engine's problems carry "
                              "W's factors) the case is skipped again: step 6 of auto ends at max_iter, 2.2e-8 "
                              "after 8,705 iterations, where W's rows converged after 10,365 (the trajectories "
                              "part by rounding; on that step's problem both forms reach the same 7.5e-8 after "
                              "20,000 plain sweeps, 8.4e-8 and 8.6e-8 with Anderson)"}


@pytest.fixture(scope="module")
def rows():
    S.warm_up(METHODS, lambda msg: None)
    out = []
    for name in S.CASES:
        out += S.run_case(name, True, METHODS, 1e-8, lambda msg: None, scene_methods=SCENE_METHODS)
    return out


def _case(rows, name):
    got = [r for r in rows if r["case"] == name]
    assert got, f"case {name} produced no row"
    return got


def _params(known):
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=known[n])) if n in known else n
            for n in S.CASES]


def test_every_case_and_method_has_a_row(rows):
    for name in S.CASES:
        got = {r["method"] for r in _case(rows, name)}
        assert set(S.METHODS) <= got, (name, got)
        for r in _case(rows, name):
            assert not str(r.get("status", "")).startswith("case crashed"), r["status"]


def test_no_nan_or_inf_without_a_failure_status(rows):
    bad = [(r["case"], r["method"], r["nan_where"]) for r in rows if r["nan_unflagged"]]
    assert not bad, bad
    # and a NaN the solver did flag is still no converged answer
    for r in rows:
        if r["nan_seen"] and "problem solve" in r["nan_where"]:
            assert not r["converged"], r


@pytest.mark.parametrize("name", _params(AUTO_KNOWN))
def test_auto_converges_where_any_method_does(rows, name):
    got = _case(rows, name)
    converged = [r["method"] for r in got if r["converged"]]
    auto = next(r for r in got if r["method"] == "auto")
    if not converged:
        pytest.skip(f"no method converges on {name}")
    assert auto["converged"], f"{converged} converge on {name}, auto ends {auto['status']} at {auto['error']:.2e}"


def test_cohesion_1e12_grain_keeps_its_shape(rows):
    """No bond breaks and the tetrahedra keep their distances (10 (h w)^2 d) with every scene method."""
    for r in _case(rows, "cohesion-1e12"):
        if r["method"] in SCENE_METHODS:
            assert r["scene_steps"] == 40 and not r["scene_stopped"], r
            assert r["bonds_intact"], r["method"]
            assert r["max_distance_change_m"] <= r["distance_bound_m"], r["method"]


@pytest.mark.xfail(strict=True, reason="at tol 1e-8 the bonded velocities are only held to tol ||c|| (see the "
                                       "ledger finding): the tetrahedra's angular velocities spread by 1e-3 |w0|")
def test_cohesion_1e12_grain_rotates_as_one_body(rows):
    for r in _case(rows, "cohesion-1e12"):
        if r["method"] in SCENE_METHODS:
            assert r["w_spread_rel"] <= r["rigid_bound_rel"], (r["method"], r["w_spread_rel"])


def test_cohesion_1e12_spread_is_the_solvers_residual():
    """The spread falls with the tolerance (newton, 1e-8 -> 1e-11: by more than 100x), shape and bonds hold:
    what fails above is the tolerance's meaning with a large c, not the bonded model."""
    scene = S.rigid_grain(True)
    spread = {}
    for tol in (1e-8, 1e-11):
        run = S.run_scene(scene, "newton", tol=tol, time_limit=10.0, keep=False)
        res = scene.check(run)
        assert run.not_converged == 0 and res["bonds_intact"], (tol, run.statuses)
        assert res["max_distance_change_m"] <= res["distance_bound_m"]
        spread[tol] = res["w_spread_rel"]
    assert spread[1e-11] <= 1e-2 * spread[1e-8], spread


def _ledger_runs(rows, name, static):
    return [r for r in _case(rows, name)
            if r["method"] in SCENE_METHODS and r.get("ledger_closure") is not None and not r["scene_stopped"]
            and not r["scene_exception"] and r["scene_not_converged"] == 0 and r["ledger_static"] == static]


@pytest.mark.parametrize("name", _params(LEDGER_KNOWN))
def test_ledger_closes_on_converged_runs(rows, name):
    """The engine's property-test bound (tests/test_engine.py) on every step of the scenes that move.

    |E_drift + W_gyro + W_stab| <= 1e-6 scale + 1e-15 J per step. At rest every term, the
    scale included, is at the residual level: there the drift is judged against the
    scene's energy scale E_ref = K0 + sum m g R instead (|sum E_drift| <= 1e-6 E_ref).
    Runs with a step that did not converge are not judged (they are in the table).
    """
    moving = _ledger_runs(rows, name, False)
    resting = _ledger_runs(rows, name, True)
    if not moving and not resting:
        pytest.skip(f"no scene run of {name} converged at every step")
    for r in moving:
        assert r["ledger_ok"], (r["method"], r["ledger_step_max"])
        assert r["ledger_residual"] <= S.LEDGER_REL, (r["method"], r["ledger_residual"])
    for r in resting:
        assert r["ledger_drift_ref"] <= S.LEDGER_REL, (r["method"], r["ledger_drift_ref"])


def test_resting_bonded_grain_at_dt_1e_7_converges_and_holds():
    """Regression: the bonds' drift correction divided the anchors' round-off by h (lcpgrain.dynamics.bonds)."""
    scene = S.resting_bonded_grain(1e-7, True)
    run = S.run_scene(scene, "nsgs", tol=1e-8, time_limit=10.0, keep=False)
    assert run.not_converged == 0, run.statuses
    assert scene.check(run)["check_ok"]


def test_frictionless_slivers_have_an_exact_reference(rows):
    """Near-singular W (kappa ~1e7): r is unique; newton and clarabel are within kappa x error of the exact r."""
    got = {r["method"]: r for r in _case(rows, "near-singular")}
    assert got["clarabel"]["r_unique"] and got["clarabel"]["exact_reference"]
    assert got["clarabel"]["kappa_Wnn"] > 1e6
    for m in ("newton", "clarabel"):
        r = got[m]
        assert r["converged"] and r["exact_rel"] <= r["kappa_Wnn"] * 10 * r["error"] + 1e-12, (m, r["exact_rel"])


def test_advice_is_consistent(rows):
    advice = S.advise(rows)
    assert set(advice) == set(S.CASES)
    for case, a in advice.items():
        if a["recommended"] is None:
            assert a["auto_matches"] == "none"
            continue
        best = next(r for r in rows if r["case"] == case and r["method"] == a["recommended"])
        assert best["converged"] and best["agrees_clarabel"]
        assert a["auto_matches"] in ("yes", "late", "no")


def test_quick_json_contract():
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(ROOT / "verification" / "stability.py"), "--quick", "--json",
                          "--cases", "interpenetration", "--methods", "nsgs", "auto", "clarabel",
                          "--out", str(ROOT / "verification" / "out" / "test")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = json.loads(out.stdout)
    assert isinstance(rows, list) and [r["method"] for r in rows] == ["nsgs", "auto", "clarabel"]
    for r in rows:
        assert set(S.KEYS) <= set(r), set(S.KEYS) - set(r)
        assert r["case"] == "interpenetration" and isinstance(r["converged"], bool)
        assert isinstance(r["nan_seen"], bool) and isinstance(r["iterations"], int)
        for k in ("error", "error_q", "wall_s", "ledger_closure"):
            assert r[k] is None or (isinstance(r[k], float) and math.isfinite(r[k])), (k, r[k])


@pytest.mark.slow
def test_full_quick_grid_every_scene_method():
    """The whole --quick grid (clarabel and prox scenes too): no unflagged NaN/inf, every case has advice."""
    rows = []
    for name in S.CASES:
        rows += S.run_case(name, True, METHODS, 1e-8, lambda msg: None)
    assert not [(r["case"], r["method"]) for r in rows if r["nan_unflagged"]]
    assert set(S.advise(rows)) == set(S.CASES)
