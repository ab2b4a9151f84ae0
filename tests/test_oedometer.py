"""The oedometer scene: sample files, loading records, both forms, Gamma, resume, CLI contract."""
import json

import h5py
import numpy as np
import pytest

from lcpgrain.cli import main
from lcpgrain.scenes.oedometer import OedometerError, gamma, load_sample, make_sample, oedometer

CONTRACT = {"n_grains", "n_bodies", "e0", "e_final", "sigma_v_max", "W_ext", "E_rupt_ledger", "dS", "bonds_broken",
            "inertial_number_max", "ledger_closure", "steps", "wall_s", "dt", "drive", "wall_loading_s", "stop"}


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    s = make_sample(40, seed=0, box=(0.12, 0.12), settle_time=0.004)
    path = tmp_path_factory.mktemp("oed") / "sample.h5"
    s.save(path)
    return s, path


def test_sample_round_trip(sample):
    s, path = sample
    s2 = load_sample(path)
    assert s2.n_grains == s.n_grains == 40
    for a, b in zip(s.grains, s2.grains):
        np.testing.assert_allclose(a.points, b.points, atol=1e-12)
        np.testing.assert_array_equal(a.tets, b.tets)
    assert s2.e0 == pytest.approx(s.e0, rel=1e-12)
    assert s.e0 == pytest.approx(s.void_ratio(s.height), rel=1e-12) and 0.5 < s.e0 < 1.5


def test_sample_file_errors(tmp_path, sample):
    with pytest.raises(FileNotFoundError):
        load_sample(tmp_path / "none.h5")
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as h:
        h.attrs["schema"] = "other"
    with pytest.raises(OedometerError, match="not an oedometer sample"):
        load_sample(bad)
    # a grain moved off its seed's shape is refused
    s, path = sample
    tampered = tmp_path / "t.h5"
    tampered.write_bytes(path.read_bytes())
    with h5py.File(tampered, "r+") as h:
        h["points"][0, 0] += 1e-4
    with pytest.raises(OedometerError, match="does not match its seed"):
        load_sample(tampered)


def test_unbreakable_loading_records(sample):
    s, _ = sample
    r = oedometer(s, False, strain=0.2, max_steps=60, record_every=5)
    c = r.curves
    assert r.n_bodies == s.n_grains and r.n_breakable == 0
    assert np.all(np.diff(c["t"]) > 0)
    A = s.box[0] * s.box[1]
    # e follows the plate height, strain the travel
    np.testing.assert_allclose(c["e"], A * (s.height - c["travel"]) / s.solid_volume - 1.0, rtol=1e-12)
    np.testing.assert_allclose(c["strain"], c["travel"] / s.height, rtol=1e-12)
    assert np.all(c["dS"] == 0) and np.all(c["bonds_broken"] == 0)
    assert r.summary["steps"] == 60 and not r.summary["reached_strain"]


def test_breakable_form_has_the_tetrahedra_and_bonds(sample):
    s, _ = sample
    r = oedometer(s, True, strain=0.2, max_steps=5, record_every=1)
    assert r.n_bodies == sum(g.n_tets for g in s.grains)
    assert r.fragments_before.size == s.n_grains  # one fragment per intact grain
    vol = np.array([g.volume for g in s.grains])
    np.testing.assert_allclose(np.sort(r.fragments_before), np.sort((6 * vol / np.pi) ** (1 / 3)), rtol=1e-9)


def test_elastic_bonds_option_books_the_springs_work(sample):
    s, _ = sample
    rigid = oedometer(s, True, strain=0.2, max_steps=5, record_every=1)
    elastic = oedometer(s, True, strain=0.2, max_steps=5, record_every=1, bond_modulus=1e10)
    assert np.all(rigid.curves["E_bond"] == 0.0)
    # the grains settle a little under their weight: their bonds' springs take work
    assert elastic.curves["E_bond"][-1] > 0.0
    with pytest.raises(ValueError, match="modulus"):
        oedometer(s, True, strain=0.2, max_steps=1, bond_modulus=-1.0)


def test_resume_is_bit_identical(sample, tmp_path):
    s, _ = sample
    full = oedometer(s, False, strain=0.2, max_steps=40, record_every=4)
    ck = tmp_path / "ck.h5"
    part = oedometer(s, False, strain=0.2, max_steps=20, record_every=4, checkpoint=ck, checkpoint_every=10)
    assert part.summary["steps"] == 20 and ck.exists()
    rest = oedometer(s, False, strain=0.2, max_steps=40, record_every=4, checkpoint=ck, checkpoint_every=10,
                     resume=True)
    for k in full.curves:
        np.testing.assert_array_equal(rest.curves[k], full.curves[k], err_msg=k)


def test_gamma_one_run(sample):
    s, _ = sample
    ref = oedometer(s, False, strain=0.2, max_steps=14)
    res = gamma(s, runs=1, seed=0, strain=0.2, max_steps=10, reference=ref)
    assert set(res) >= {"gamma_mean", "gamma_std", "gamma_ledger_mean", "runs"}
    row = res["runs"][0]
    assert len(res["runs"]) == 1 and set(row) >= {"E_rupt", "dS", "gamma", "strain", "strain_end"}
    # the two works are compared at the common strain: here the run's end (the reference ran longer)
    assert row["strain"] == pytest.approx(min(row["strain_end"], ref.curves["strain"][-1]))
    assert row["strain"] <= ref.curves["strain"][-1]
    with pytest.raises(OedometerError, match="runs"):
        gamma(s, runs=0)


def test_gamma_paired_control(sample):
    """A weak grain (C_n 100 Pa) breaks under gravity: its control holds the same bonds and differs from then on."""
    from lcpgrain.scenes.oedometer import differential_gamma

    s, _ = sample
    ref = oedometer(s, False, strain=0.2, max_steps=14)
    res = gamma(s, runs=1, seed=0, strain=0.2, max_steps=10, reference=ref, C_n=100.0)
    row = res["runs"][0]
    assert row["dS"] > 0 and row["dS_paired"] == row["dS"]
    assert row["control_wall_s"] > 0 and row["control_scale_max"] >= 10.0
    flags = np.arange(s.n_grains) == row["grain"]
    run = oedometer(s, flags, strain=0.2, max_steps=10, C_n=100.0)
    ctl = oedometer(s, flags, hold=flags, strain=0.2, max_steps=10, C_n=100.0)
    assert ctl.summary["bond_points_broken"] == 0 and ctl.curves["dS"][-1] == 0.0
    assert run.summary["bond_points_broken"] > 0
    assert (row["strain_paired"], row["E_rupt_paired"]) == differential_gamma(run.curves, ctl.curves)
    assert row["strain_end_control"] == ctl.curves["strain"][-1]
    assert res["paired_runs"] == 1 and res["gamma_paired_mean"] == row["E_rupt_paired"] / row["dS"]
    noisy = gamma(s, runs=1, seed=0, strain=0.2, max_steps=10, reference=ref, C_n=100.0, paired_noise=True)
    ctl2 = oedometer(s, flags, hold=flags, hold_factor=1000.0, strain=0.2, max_steps=10, C_n=100.0)
    assert ctl2.summary["hold_scale_max"] >= 1000.0 and ctl2.summary["bond_points_broken"] == 0
    assert noisy["runs"][0]["E_noise_paired"] == differential_gamma(ctl2.curves, ctl.curves)[1]
    assert noisy["noise_E_paired"] == abs(noisy["runs"][0]["E_noise_paired"])
    assert res["noise_E_paired"] is None
    plain = gamma(s, runs=1, seed=0, strain=0.2, max_steps=10, reference=ref, C_n=100.0, paired=False)
    assert "E_rupt_paired" not in plain["runs"][0] and plain["paired_runs"] == 0
    assert plain["runs"][0]["E_rupt"] == row["E_rupt"]


def test_bad_parameters(sample):
    s, _ = sample
    with pytest.raises(OedometerError, match="strain"):
        oedometer(s, False, strain=1.5)
    with pytest.raises(OedometerError, match="too large"):
        oedometer(s, False, dt=0.01)


def test_cli_contract(sample, tmp_path, capsys):
    _, path = sample
    out = tmp_path / "r.h5"
    code = main(["oedometer", "--grains", "40", "--sample", str(path), "--strain", "0.0005", "--unbreakable",
                 "--json", "--out", str(out)])
    row = json.loads(capsys.readouterr().out)
    assert code == 0 and CONTRACT <= set(row)
    assert row["n_grains"] == 40 and out.exists()
    assert main(["oedometer", "--grains", "41", "--sample", str(path), "--json"]) == 1
    assert "41" in capsys.readouterr().err


def test_values_at_a_strain_take_the_first_crossing():
    from lcpgrain.scenes.oedometer import at_strain

    # the plate goes down to 0.1, bounces back to 0.05, then on to 0.3
    c = {"strain": np.array([0.0, 0.1, 0.1, 0.05, 0.3]), "W": np.array([0.0, 1.0, 2.0, 2.5, 5.0])}
    assert at_strain(c, "W", 0.05) == pytest.approx(0.5)
    assert at_strain(c, "W", 0.1) == pytest.approx(1.0)
    np.testing.assert_allclose(at_strain(c, "W", np.array([0.0, 0.3, 0.5])), [0.0, 5.0, 5.0])


def _result(strain, W, dS):
    from lcpgrain.scenes.oedometer import OedometerResult

    n = len(strain)
    z = np.zeros(n)
    curves = {"strain": np.asarray(strain, float), "W_ext": np.asarray(W, float), "dS": np.asarray(dS, float),
              "sigma_v": z + 1.0, "e": z, "E_rupt": z}
    return OedometerResult(1, 1, 0, 0.5, curves, {})


def test_energy_split_of_known_curves(tmp_path):
    from lcpgrain.scenes.oedometer import energy_split, plot_energy_split

    eps = np.linspace(0.0, 0.1, 11)
    dS = np.clip(eps - 0.03, 0.0, None) * 1e-2          # cracks from 3 % strain on, m^2
    W_u = 100.0 * eps                                    # J
    E_true = 2.0 * dS * 10.0 + 30.0 * np.clip(eps - 0.03, 0.0, None)
    brk, unb = _result(eps, W_u - E_true, dS), _result(eps, W_u, np.zeros_like(eps))
    sp = energy_split(brk, unb, 20.0, 5.0)
    np.testing.assert_allclose(sp["E_rupt"], E_true, atol=1e-12)
    np.testing.assert_allclose(sp["E_surf"], 20.0 * dS)
    np.testing.assert_allclose(sp["E_surf"] + sp["E_redist"], sp["E_rupt"], atol=1e-12)
    # both are linear in strain past 3 %: the fits are exact
    assert sp["fit_surf"][0] == pytest.approx(20.0 * 1e-2, rel=1e-9)
    assert sp["fit_redist"][0] == pytest.approx(30.0, rel=1e-9)
    assert sp["n_fit"] == 7
    np.testing.assert_allclose(sp["band_surf"][1] - sp["band_surf"][0], 10.0 * dS)
    assert sp["share_surf"] == pytest.approx(20.0 * dS[-1] / E_true[-1])
    png = plot_energy_split(sp, tmp_path / "split.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(OedometerError, match="gamma"):
        energy_split(brk, unb, float("nan"))


def test_cli_gamma_argument_errors(tmp_path, capsys):
    bad = tmp_path / "g.json"
    bad.write_text("{}")
    for arg in ("ten", str(bad), "1,2,3", "5,-1"):
        assert main(["oedometer", "--grains", "3", "--gamma", arg, "--sample", str(tmp_path / "none.h5")]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--gamma" in err[0], err


def test_gamma_summary_reports_the_noise_of_unbroken_runs():
    from lcpgrain.scenes.oedometer import gamma_summary

    rows = [{"E_rupt": 0.03, "E_rupt_ledger": 0.001, "dS": 0.002, "gamma": 15.0, "gamma_ledger": 0.5},
            {"E_rupt": 0.05, "E_rupt_ledger": 0.002, "dS": 0.004, "gamma": 12.5, "gamma_ledger": 0.5},
            {"E_rupt": 0.03, "E_rupt_ledger": 0.0, "dS": 0.0, "gamma": None, "gamma_ledger": None},
            {"E_rupt": -0.04, "E_rupt_ledger": 0.0, "dS": 0.0, "gamma": None, "gamma_ledger": None}]
    g = gamma_summary(rows)
    assert g["gamma_mean"] == pytest.approx(13.75) and g["gamma_std"] == pytest.approx(np.std([15, 12.5], ddof=1))
    assert (g["broken_runs"], g["unbroken_runs"]) == (2, 2)
    assert g["noise_E"] == pytest.approx(np.sqrt((0.03 ** 2 + 0.04 ** 2) / 2))
    assert g["noise_gamma"] == pytest.approx(g["noise_E"] / 0.003)
    assert g["gamma_fit"] == pytest.approx((0.03 * 0.002 + 0.05 * 0.004) / (0.002 ** 2 + 0.004 ** 2))
    assert gamma_summary(rows[:2])["noise_E"] is None


def test_quasi_static_above_is_the_largest_stress_with_a_large_inertial_number():
    from lcpgrain.scenes.oedometer.loading import _quasi_static_above

    c = {"sigma_v": np.array([0.0, 10.0, 200.0, 5e3, 2e4, 1e6, 3e3]),
         "inertial_number": np.array([np.nan, 0.05, 4e-3, 1.1e-3, 9e-4, 1e-6, 2e-3])}
    assert _quasi_static_above(c) == 5e3          # the unloading record (3 kPa, I 2e-3) lies below it
    c["inertial_number"] = np.full(7, 1e-4)
    assert _quasi_static_above(c) == 0.0


def test_differential_stops_at_the_reference_largest_strain(tmp_path):
    """A jammed rigid reference stops short: beyond its largest strain there is no differential E_rupt."""
    from lcpgrain.scenes.oedometer import differential_curve, energy_split, plot_energy_split

    eps = np.linspace(0.0, 0.1, 11)
    dS = np.clip(eps - 0.03, 0.0, None) * 1e-2
    W_u = 100.0 * eps
    E_true = 2.0 * dS * 10.0 + 30.0 * np.clip(eps - 0.03, 0.0, None)
    brk = _result(eps, W_u - E_true, dS)
    short = _result(eps[:8], W_u[:8], np.zeros(8))        # the reference ends at 7 % strain
    e, E = differential_curve(brk.curves, short.curves)
    np.testing.assert_allclose(e, eps[:8])
    np.testing.assert_allclose(E, E_true[:8], atol=1e-12)
    sp = energy_split(brk, short, 20.0, 5.0)
    np.testing.assert_array_equal(sp["in_reference"], eps <= 0.07 + 1e-15)
    assert sp["last_in_reference"] == 7
    assert sp["n_fit"] == 4                               # 4, 5, 6, 7 % (dS > 0 and within the reference)
    assert sp["fit_redist"][0] == pytest.approx(30.0, rel=1e-9)
    assert sp["share_surf"] == pytest.approx(20.0 * dS[7] / E_true[7])
    # held at its last value, the reference would give a falling E_rupt past 7 %: not in the fits
    assert sp["E_rupt"][-1] < E_true[-1]
    png = plot_energy_split(sp, tmp_path / "split.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sample_at_a_state_puts_the_grains_where_the_bodies_are(sample, tmp_path):
    from lcpgrain.dynamics.simulation import Simulation
    from lcpgrain.scenes.oedometer import loading_model, sample_at

    s, _ = sample
    kw = dict(velocity=0.05, dt=2e-4, tol=1e-4, solver="auto", C_n=1e6, mu=0.4, mu_wall=0.0, stress=None,
              machine_stiffness=1e7, plate_mass=1.0)
    model, _, kp = loading_model(s, np.zeros(s.n_grains, dtype=bool), **kw)
    sim = Simulation(model, keep_history=False)
    sim.run(40)
    st = sim.state
    moved = sample_at(s, model, st, preload_steps=40)
    assert moved.info["preload_steps"] == 40 and moved.n_grains == s.n_grains
    for k, g in enumerate(moved.grains):   # each grain's vertices are its body's at the state's pose
        np.testing.assert_allclose(g.hull.centroid, st.x[k], atol=1e-12)
        world = model.shapes.world_vertices(k, st.x[k], st.R[k])
        np.testing.assert_allclose(np.sort(g.hull.vertices, axis=0), np.sort(world, axis=0), atol=1e-12)
    assert moved.height < s.height and moved.e0 < s.e0      # the plate pushed the top down
    assert moved.height == pytest.approx(max(g.hull.vertices[:, 2].max() for g in moved.grains), rel=1e-15)
    # saved and read back (the grains fitted to their seeds again), then both forms build on it
    back = load_sample(moved.save(tmp_path / "moved.h5"))
    assert back.e0 == pytest.approx(moved.e0, rel=1e-12)
    mb, _, _ = loading_model(back, np.ones(s.n_grains, dtype=bool), **kw)
    assert mb.bonds is not None and mb.n > s.n_grains
    with pytest.raises(OedometerError, match="not the sample's grains"):
        sample_at(s, mb, st)
    from lcpgrain.dynamics.model import ModelError, initial_state
    with pytest.raises(ModelError, match="shape"):
        sample_at(s, model, initial_state(mb))      # a state of another model


def test_implicit_machine_spring_allows_a_step_beyond_the_explicit_limit(sample):
    s, _ = sample
    lim = np.sqrt(1.0 / 1e7)                        # plate 1 kg on the 1e7 N/m machine spring
    with pytest.raises(OedometerError, match="too large for the machine spring.*plate_spring='implicit'"):
        oedometer(s, False, dt=2 * lim, max_steps=2)
    with pytest.raises(OedometerError, match="plate_spring must be"):
        oedometer(s, False, plate_spring="semi", max_steps=2)
    r = oedometer(s, False, dt=2 * lim, plate_spring="implicit", max_steps=40, record_every=5)
    ref = oedometer(s, False, dt=lim / 2, max_steps=160, record_every=20)   # the explicit spring, same time span
    c, cr = r.curves, ref.curves
    assert np.all(np.isfinite(c["travel"])) and c["t"][-1] == pytest.approx(cr["t"][-1], rel=1e-9)
    # the plate follows the drive in both: the same travel at the end to a few percent of it
    assert c["travel"][-1] == pytest.approx(cr["travel"][-1], rel=0.05)
    assert r.summary["ledger_closure"] < 1e-5


def test_stress_stop_ends_the_run_where_sigma_v_reaches_it(sample, tmp_path):
    s, _ = sample
    free = oedometer(s, False, strain=0.2, max_steps=400, record_every=10, max_stress=None)
    sig = free.curves["sigma_v"]
    assert sig.max() > 2e4 and free.summary["stop"] == "steps"
    ck = tmp_path / "ck.h5"
    r = oedometer(s, False, strain=0.2, max_steps=400, record_every=10, max_stress=2e4, checkpoint=ck)
    c = r.curves
    assert r.summary["stop"] == "stress" and not r.summary["reached_strain"]
    assert c["sigma_v"][-1] >= 2e4 and np.all(c["sigma_v"][:-1] < 2e4)
    # the same run up to there: the step where the free run first reached the stress
    n = r.summary["steps"]
    assert n < 400 and free.curves["t"][np.argmax(sig >= 2e4)] >= c["t"][-1]
    np.testing.assert_array_equal(c["sigma_v"][:-1], sig[:len(c["sigma_v"]) - 1])
    again = oedometer(s, False, strain=0.2, max_steps=400, record_every=10, max_stress=2e4, checkpoint=ck,
                      resume=True)
    assert again.summary["steps"] == n and again.summary["stop"] == "stress"
    with pytest.raises(OedometerError, match="max_stress"):
        oedometer(s, False, max_stress=-1.0, max_steps=2)


def test_inertial_drive_speeds_up_once_loaded_and_leaves_the_loose_phase_alone(sample):
    s, _ = sample
    kw = dict(strain=0.2, dt=1e-3, plate_spring="implicit", max_steps=150, record_every=5)
    const = oedometer(s, False, **kw)
    servo = oedometer(s, False, drive="inertial", **kw)
    c, k = servo.curves, const.curves
    assert servo.summary["drive"] == "inertial" and const.summary["drive"] == "constant"
    np.testing.assert_array_equal(k["drive_velocity"], 0.01)
    fast = np.flatnonzero(c["drive_velocity"] > 0.01)
    assert fast.size and fast[0] > 0
    i = fast[0]
    # before the servo acts the two runs are the same bits; it acts only where the sample carries load
    for key in ("travel", "sigma_v", "W_ext"):
        np.testing.assert_array_equal(c[key][:i], k[key][:i], err_msg=key)
    assert c["sigma_v"][i - 1] > 1e3
    # where it acts the drive is faster and the stress higher at the same time (a stiffer response sooner)
    assert c["drive_velocity"][-1] > 1.5 * 0.01 and c["sigma_v"][-1] > 1.2 * k["sigma_v"][-1]
    # the speed rises by at most e per servo time (0.02 s): 5 records of 5 ms
    assert np.all(c["drive_velocity"][1:] <= c["drive_velocity"][:-1] * np.exp(5e-3 / 0.02) * (1 + 1e-12))
    with pytest.raises(OedometerError, match="drive must be"):
        oedometer(s, False, drive="fast", max_steps=2)
    with pytest.raises(OedometerError, match="max_velocity"):
        oedometer(s, False, drive="inertial", max_velocity=1e-3, max_steps=2)


def test_inertial_drive_resumes_bit_identically(sample, tmp_path):
    s, _ = sample
    kw = dict(strain=0.2, dt=1e-3, plate_spring="implicit", record_every=5, drive="inertial")
    full = oedometer(s, False, max_steps=120, **kw)
    assert full.curves["drive_velocity"][-1] > 0.01            # the servo acts before the checkpoint
    ck = tmp_path / "ck.h5"
    oedometer(s, False, max_steps=100, checkpoint=ck, resume=True, **kw)     # a fresh start with resume
    rest = oedometer(s, False, max_steps=120, checkpoint=ck, resume=True, **kw)
    for key in full.curves:
        np.testing.assert_array_equal(rest.curves[key], full.curves[key], err_msg=key)
    for key in ("shock_gain_J", "shock_gain_steps"):
        assert rest.summary[key] == full.summary[key], key
    with pytest.raises(OedometerError, match="written by a run with drive inertial.*resumed with constant"):
        oedometer(s, False, max_steps=120, checkpoint=ck, resume=True, **{**kw, "drive": "constant"})


def test_cli_drive_and_stop_options(sample, tmp_path, capsys):
    _, path = sample
    base = ["oedometer", "--grains", "40", "--sample", str(path), "--unbreakable", "--json"]
    assert main(base + ["--strain", "0.2", "--max-stress", "2e4", "--dt", "1e-3", "--plate-spring", "implicit",
                        "--drive", "inertial"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["stop"] == "stress" and row["drive"] == "inertial" and row["dt"] == 1e-3
    assert 0 < row["wall_loading_s"] <= row["wall_s"]
    assert main(base + ["--max-stress", "-1"]) == 1
    assert "--max-stress" in capsys.readouterr().err
    # a stiffer machine: the same drive jams the sample at a smaller strain (F/k less travel)
    stiff = ["--strain", "0.2", "--max-stress", "2e4", "--dt", "1e-3", "--plate-spring", "implicit", "--drive",
             "inertial"]
    assert main(base + stiff + ["--machine-stiffness", "1e9"]) == 0
    row9 = json.loads(capsys.readouterr().out)
    assert row9["stop"] == "stress" and row9["steps"] < row["steps"]
    assert main(base + ["--machine-stiffness", "0"]) == 1
    assert "--machine-stiffness" in capsys.readouterr().err


def test_interpenetration_is_measured_and_warned(sample, capsys):
    from lcpgrain.scenes.oedometer import OVERLAP_WARN

    s, path = sample
    tight = oedometer(s, False, strain=0.2, dt=1e-3, tol=1e-4, plate_spring="implicit", drive="inertial",
                      max_steps=150, record_every=5)
    assert len(tight.curves["overlap"]) == len(tight.curves["t"])
    assert 0.0 <= tight.scalars()["overlap_max"] < OVERLAP_WARN
    # the energy the solves created: >= 0, and at most what the plate put in at this tolerance
    assert 0.0 <= tight.summary["shock_gain_J"] <= tight.scalars()["W_ext"]
    assert tight.summary["shock_gain_steps"] <= tight.summary["steps"]
    # a tolerance far too loose lets the grains pass into each other: measured, and the CLI says so
    base = ["oedometer", "--grains", "40", "--sample", str(path), "--unbreakable", "--json", "--strain", "0.03",
            "--dt", "2e-3", "--plate-spring", "implicit", "--drive", "inertial", "--tol", "0.3"]
    assert main(base) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["overlap_max"] > OVERLAP_WARN
    assert "interpenetrate" in cap.err


def test_factor_reuse_refine_reuses_the_factors_and_follows_the_exact_run(sample):
    s, _ = sample
    kw = dict(strain=0.2, max_steps=30, record_every=5, tol=1e-4)
    exact = oedometer(s, True, **kw)
    refine = oedometer(s, True, factor_reuse="refine", **kw)
    fe, fr = exact.summary["factorisations"], refine.summary["factorisations"]
    assert refine.summary["factor_reuse"] == "refine" and fe["solves"] == fr["solves"] > 20
    assert fr["misses"] < 0.5 * fe["misses"]          # the moving grains keep their factors
    ce, cr = exact.curves, refine.curves
    for key in ("travel", "e", "W_ext"):
        np.testing.assert_allclose(cr[key], ce[key], rtol=1e-6, atol=1e-12, err_msg=key)
    with pytest.raises(OedometerError, match="factor_reuse"):
        oedometer(s, True, factor_reuse="loose", max_steps=2)


def test_step_time_limit_ends_slow_solves_and_counts_them(sample):
    s, _ = sample
    free = oedometer(s, False, strain=0.2, max_steps=200, record_every=20)
    assert free.summary["steps_time_limited"] == 0
    # a budget below one solve's cost: the loaded steps end at their best iterate, counted
    r = oedometer(s, False, strain=0.2, max_steps=200, record_every=20, step_time_limit=1e-5)
    n = r.summary["steps_time_limited"]
    assert 0 < n <= r.summary["steps_not_converged"] <= r.summary["solver_calls"]
    with pytest.raises(OedometerError, match="step_time_limit"):
        oedometer(s, False, step_time_limit=0.0, max_steps=2)
