"""The demo's study part: its oedometer settings and the summary lines saying what broke."""
import numpy as np
import pytest

from lcpgrain.demo import OEDOMETER_SETTINGS, _oedometer_lines
from lcpgrain.scenes.oedometer import OedometerResult, default_box_side, gamma_summary


def _result(strain, W, dS, broken, sigma, E_rupt):
    n = len(strain)
    c = {"strain": np.asarray(strain, float), "W_ext": np.asarray(W, float), "dS": np.asarray(dS, float),
         "bonds_broken": np.asarray(broken, float), "sigma_v": np.asarray(sigma, float),
         "E_rupt": np.asarray(E_rupt, float), "e": np.full(n, 0.9), "inertial_number": np.full(n, 1e-4)}
    return OedometerResult(40, 40, 0, 0.92, c, {"steps": n})


def _pair():
    # the rigid reference jams at 0.2 % strain; the breakable run goes on to 0.3 %
    ru = _result([0.0, 0.001, 0.002, 0.002], [0.0, 0.01, 0.03, 0.031], [0] * 4, [0] * 4, [0, 1e4, 2e5, 3e5], [0] * 4)
    rb = _result([0.0, 0.001, 0.002, 0.003], [0.0, 0.01, 0.02, 0.05], [0, 0, 1e-4, 5e-4], [0, 0, 2, 6],
                 [0, 1e4, 5e4, 4e4], [0, 0, 1e-5, 4e-5])
    return {"unbreakable": ru, "breakable": rb}


def test_settings_are_the_dense_study_scaled_sample_and_the_study_law():
    s = OEDOMETER_SETTINGS
    assert s["box"] == pytest.approx(default_box_side(s["grains"]), abs=5e-4)
    assert (s["C_n"], s["mu"]) == (1e6, 0.4)  # the study's material law
    assert s["tol"] == 1e-4 and s["gamma_runs"] >= 2


def test_lines_say_what_broke_with_gamma_spread_and_noise_floor():
    rows = [{"grain": 3, "E_rupt": 0.03, "E_rupt_ledger": 1e-5, "dS": 0.002, "gamma": 15.0, "gamma_ledger": 5e-3,
             "bonds_broken": 4, "strain": 0.0018, "sigma_v": 2e5, "wall_s": 30.0},
            {"grain": 7, "E_rupt": 0.05, "E_rupt_ledger": 2e-5, "dS": 0.004, "gamma": 12.5, "gamma_ledger": 5e-3,
             "bonds_broken": 9, "strain": 0.0018, "sigma_v": 2e5, "wall_s": 30.0},
            {"grain": 9, "E_rupt": -0.004, "E_rupt_ledger": 0.0, "dS": 0.0, "gamma": None, "gamma_ledger": None,
             "bonds_broken": 0, "strain": 0.0018, "sigma_v": 2e5, "wall_s": 30.0}]
    g = gamma_summary(rows)
    text = "\n".join(_oedometer_lines(_pair(), g, 3))
    assert "6 bond faces broken" in text and "dS 5 cm^2" in text and "sigma_v max 50 kPa" in text
    assert "unbreakable 300 kPa" in text and "E_rupt (ledger, cohesion work) 4e-05 J" in text
    # differential at the common strain 0.2 %: W_unb 0.03 - W_brk 0.02
    assert "differential E_rupt 0.01 J at the common strain 0.2 %" in text
    assert f"Gamma (2 of 3 runs broke): 13.8 +- {np.std([15, 12.5], ddof=1):.3g} N/m" in text
    assert "noise floor: 1 run(s) did not break: RMS differential E_rupt 0.004 J, 1.33 N/m at the median dS of the broken runs (Gamma / noise floor = 10)" in text
    assert "grain 9: 0 faces" in text and "not resolved" not in text
    # a noisier control: Gamma under twice the noise floor is said to be unresolved
    rows[2]["E_rupt"] = -0.03
    text = "\n".join(_oedometer_lines(_pair(), gamma_summary(rows), 3))
    assert "(Gamma / noise floor = 1.4: below 2, Gamma is not resolved at this size)" in text
    assert "paired control" not in text
    # with the paired control (each broken run's grain held unbreakable)
    rows[0].update(E_rupt_paired=0.02, dS_paired=0.002, strain_paired=0.0017)
    rows[1].update(E_rupt_paired=0.06, dS_paired=0.004, strain_paired=0.0016)
    rows[2].update(E_rupt_paired=0.0, dS_paired=0.0, strain_paired=0.0018)
    text = "\n".join(_oedometer_lines(_pair(), gamma_summary(rows), 3))
    assert f"2 runs): 12.5 +- {np.std([10, 15], ddof=1):.3g} N/m, slope 14 N/m" in text
    assert "grain 3: 4 faces, dS 20 cm^2, E_rupt 0.03 J at strain 0.18 %, sigma_v 200 kPa; paired 0.02 J at 0.17 %" in text
    assert "grain 9: 0 faces, dS 0 cm^2, E_rupt -0.03 J at strain 0.18 %, sigma_v 200 kPa, 30 s" in text


def test_lines_say_when_nothing_broke():
    res = _pair()
    rb = res["breakable"]
    for k in ("dS", "bonds_broken", "E_rupt"):
        rb.curves[k] = np.zeros_like(rb.curves[k])
    rows = [{"grain": 1, "E_rupt": 0.002, "E_rupt_ledger": 0.0, "dS": 0.0, "gamma": None, "gamma_ledger": None,
             "bonds_broken": 0, "strain": 0.002, "sigma_v": 1e3}]
    text = "\n".join(_oedometer_lines(res, gamma_summary(rows), 1))
    assert "breakage: NONE" in text and "none of the 1 runs broke" in text and "Gamma (" not in text
    assert "RMS differential E_rupt 0.002 J" in text
