"""``auto`` with a budget (time_limit / max_iter): it keeps going until tol or the budget is spent.

The hard case is :func:`lcpgrain.generate.pressed_cubes`: on it NSGS stalls and, without a
budget, the Newton fallback is stopped by its check after 50 steps, while Newton left to
run converges.
"""
import json
import time

import numpy as np
import pytest

import lcpgrain
from lcpgrain.generate import pressed_cubes, random_local_problem
from lcpgrain.io.fclib import read_problem, read_solution, write_problem
from lcpgrain.residual import fc3d_error
from lcpgrain.solvers import SolverOptionError
from lcpgrain.solvers.auto import Options
from lcpgrain.solvers.newton import solve_newton
from lcpgrain.solvers.nsgs import solve_nsgs

TOL = 1e-8


@pytest.fixture(scope="module")
def stack():
    """44 contacts: NSGS stalls near 0.15, Newton from r = 0 converges in about 100 steps."""
    for method in ("auto", "nsgs", "newton", "prox"):   # compile outside the timed calls
        lcpgrain.solve(random_local_problem(m=3, seed=0), method=method, tol=1e-6)
    return pressed_cubes(shape=(2, 1, 3), plate_mass=1e6, seed=0).to_local()


def _same(a, b):
    return (np.array_equal(a.r, b.r) and a.error == b.error and a.iterations == b.iterations
            and a.status == b.status and a.info["phases"] == b.info["phases"])


def test_pressed_cubes_is_a_hard_case_without_budget(stack):
    """Without a budget auto stops early: NSGS stalled, Newton stopped by the fallback check."""
    res = lcpgrain.solve(stack, method="auto", tol=TOL)
    assert not res.converged and res.status == "stalled"
    assert [p[:2] for p in res.info["phases"]] == [("nsgs", "stalled"), ("newton", "stalled")]
    assert res.info["phases"][1][2] == Options().fallback_check
    assert res.info["final_method"] == "nsgs"
    assert res.error > 1e3 * TOL


def test_no_budget_is_nsgs_then_one_checked_newton(stack):
    """Without a budget: exactly NSGS's phase, then Newton from r = 0 with the check (bit for bit)."""
    o = Options()
    res = lcpgrain.solve(stack, method="auto", tol=TOL)
    first = solve_nsgs(stack, tol=TOL, max_iter=o.nsgs_sweeps, r0=None, time_limit=None, history=True,
                       stall_sweeps=o.stall_sweeps, predict_sweeps=o.predict_sweeps, anderson=o.anderson,
                       anderson_every=o.anderson_every, body_form=o.body_form)
    second = solve_newton(stack, tol=TOL, max_iter=None, r0=None, time_limit=None, history=True,
                          check_at=o.fallback_check, check_above=first.error)
    best = first if first.error <= second.error else second
    assert np.array_equal(res.r, best.r) and res.error == best.error
    assert res.iterations == first.iterations + second.iterations
    assert res.info["phases"] == [("nsgs", first.status, first.iterations, first.error),
                                  ("newton", second.status, second.iterations, second.error)]


@pytest.mark.parametrize("budget", [{"time_limit": 20.0}, {"max_iter": 100_000}])
def test_budget_reaches_tol_and_names_the_final_method(stack, budget):
    early = lcpgrain.solve(stack, method="auto", tol=TOL)
    t0 = time.perf_counter()
    res = lcpgrain.solve(stack, method="auto", tol=TOL, **budget)
    wall = time.perf_counter() - t0
    assert res.converged and res.error <= TOL < early.error
    assert res.method == "auto" and res.info["final_method"] == "newton"
    final = res.info["phases"][res.info["final_phase"]]
    assert final[0] == "newton" and final[1] == "converged" and final[3] == res.error
    assert res.error == fc3d_error(stack, res.r)[0]           # the error of r itself
    assert res.iterations == sum(p[2] for p in res.info["phases"])
    assert wall < 10.0


def test_max_iter_budget_is_deterministic_and_a_cap_on_the_total(stack):
    """A max_iter budget too small for tol: spent exactly, the same result twice, every kind of restart run."""
    a = lcpgrain.solve(stack, method="auto", tol=1e-14, max_iter=20_000, restart_steps=20)
    b = lcpgrain.solve(stack, method="auto", tol=1e-14, max_iter=20_000, restart_steps=20)
    assert _same(a, b)
    strip = [{k: v for k, v in s.items() if k != "wall_s"} for s in a.info["schedule"]]
    assert strip == [{k: v for k, v in s.items() if k != "wall_s"} for s in b.info["schedule"]]
    assert a.status == "max_iter" and a.iterations == 20_000
    kinds = {(s["method"], s["start"], s["options"].get("rho_scale")) for s in a.info["schedule"][1:]}
    assert {("newton", "zero", None), ("nsgs", "best", None), ("prox", "best", None),
            ("newton", "best", Options().restart_rho)} <= kinds
    caps = [s["cap"] for s in a.info["schedule"] if s["method"] == "newton" and s["start"] == "zero"]
    assert caps[:3] == [20, 40, 80]                        # the fallback from r = 0 runs again, longer
    # the result is the best iterate of all phases, far below where the early stop ends
    assert a.error == min(p[3] for p in a.info["phases"]) == a.info["phases"][a.info["final_phase"]][3]
    assert a.error < 1e-6 < lcpgrain.solve(stack, method="auto", tol=1e-14).error


def test_schedule_ends_stalled_when_nothing_new_is_left():
    """Phases that end below their cap, or at the same cap, from the same start are not run again:
    status "stalled" with budget left."""
    p = random_local_problem(m=12, seed=3)
    kw = dict(tol=1e-300, max_iter=10 ** 9, fallback="prox", fallback_iter=5)
    res = lcpgrain.solve(p, method="auto", **kw)
    assert res.status == "stalled" and res.iterations < 10 ** 9 and res.error < 1e-12
    starts = [(s["method"], s["start"], s["cap"]) for s in res.info["schedule"]]
    assert starts.count(("prox", "zero", 5)) == 1
    assert _same(res, lcpgrain.solve(p, method="auto", **kw))


def test_time_limit_is_honoured_across_phases(stack):
    early = lcpgrain.solve(stack, method="auto", tol=TOL)
    limit = 0.5
    t0 = time.perf_counter()
    res = lcpgrain.solve(stack, method="auto", tol=1e-15, time_limit=limit, restart_steps=20)
    wall = time.perf_counter() - t0
    assert res.status == "time_limit" and not res.converged
    assert len(res.info["phases"]) >= 3                  # it went on after NSGS and the first Newton
    assert limit <= wall <= limit + 0.15, wall
    assert res.error == min(p[3] for p in res.info["phases"]) < early.error


def test_a_cap_is_not_a_budget(stack):
    """spend_budget=False: a time_limit the solve does not reach changes nothing (no restarts)."""
    plain = lcpgrain.solve(stack, method="auto", tol=TOL)
    capped = lcpgrain.solve(stack, method="auto", tol=TOL, time_limit=60.0, spend_budget=False)
    assert _same(capped, plain) and not capped.converged
    assert capped.wall_s < 30.0                 # the budgeted solve converges only by spending it
    spent = lcpgrain.solve(stack, method="auto", tol=TOL, time_limit=60.0)
    assert spent.converged and spent.info["phases"][1][2] > Options().fallback_check   # Newton past its check


def test_restart_options_are_checked(stack):
    for bad, match in (({"restart_steps": 0}, "restart_steps"), ({"restart_rho": -1.0}, "restart_rho"),
                       ({"restart_rho": float("inf")}, "restart_rho")):
        with pytest.raises(SolverOptionError, match=match):
            lcpgrain.solve(stack, method="auto", tol=TOL, time_limit=1.0, **bad)


def test_cli_json_error_is_that_of_the_written_solution(stack, tmp_path, capsys):
    from lcpgrain.cli import main

    path = write_problem(tmp_path / "stack.hdf5", pressed_cubes(shape=(2, 1, 3), plate_mass=1e6, seed=0))
    out = tmp_path / "solved.hdf5"
    code = main(["solve", str(path), "--tol", "1e-8", "--time-limit", "30", "--json", "--out", str(out)])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data["converged"] and data["method"] == "auto" and data["final_method"] == "newton"
    assert [ph[0] for ph in data["phases"]][-1] == "newton"
    r = read_solution(out)["r"]
    assert data["error"] == fc3d_error(read_problem(out).to_local(), r)[0]
    # without a budget: the early stop, and the final method is NSGS's
    code = main(["solve", str(path), "--tol", "1e-8", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 2 and data["status"] == "stalled" and data["final_method"] == "nsgs"
    # another method: its own name
    code = main(["solve", str(path), "--tol", "1e-8", "--method", "newton", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert data["final_method"] == "newton" and "phases" not in data
