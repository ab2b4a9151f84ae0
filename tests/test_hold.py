"""Held bonds (the Gamma protocol's paired control): the same run until a bond would break, then a rigid grain."""
import dataclasses

import numpy as np
import pytest

from lcpgrain.dynamics.bonds import HOLD_FACTOR, BondError
from lcpgrain.dynamics.model import initial_state
from lcpgrain.dynamics.model import ModelError
from lcpgrain.dynamics.simulation import Simulation
from lcpgrain.dynamics.step import step
from lcpgrain.geometry.grains import random_grain
from lcpgrain.scenes.build import grain_model
from lcpgrain.scenes.oedometer import gamma_summary

from test_bonds import _plate_scene


@pytest.fixture(scope="module")
def runs():
    """The plate scene of test_bonds (3 bonded grains, bonds break at step 28, a grain comes apart about
    ten steps later) and its held twin, 48 steps."""
    model, _ = _plate_scene()
    held = dataclasses.replace(model, bonds=model.bonds.with_hold([0, 1, 2]))
    sa = sb = initial_state(model)
    out = []
    for _ in range(48):
        sa, ra = step(model, sa)
        sb, rb = step(held, sb)
        out.append((sa, ra, sb, rb))
    return model, held, out


def test_held_run_is_the_same_until_the_first_break(runs):
    model, held, out = runs
    first = next(k for k, (sa, *_) in enumerate(out) if not sa.bond_state.intact.all())
    assert 5 < first < len(out) - 2          # the scene breaks within the run, after some resting steps
    for sa, ra, sb, rb in out[:first]:
        np.testing.assert_array_equal(rb.r, ra.r)
        np.testing.assert_array_equal(sb.x, sa.x)
        np.testing.assert_array_equal(sb.v, sa.v)
        assert sb.bond_state.scale is None
    for sa, ra, sb, rb in out[first:]:
        assert sb.bond_state.intact.all()
        assert held.bonds.fragments(sb.bond_state)[0] == 3
        assert rb.solver["status"] == "converged"
    assert model.bonds.fragments(out[-1][0].bond_state)[0] > 3
    sc = out[-1][2].bond_state.scale
    # only the points that reached their cone got a larger cohesion, by powers of HOLD_FACTOR
    assert sc.max() >= HOLD_FACTOR and (sc == 1.0).any()
    k = np.log(sc) / np.log(HOLD_FACTOR)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)


def test_held_reactions_stay_inside_the_raised_cones(runs):
    _, held, out = runs
    B = held.bonds
    for _, _, sb, rb in out:
        bonded, c, _ = B.match(rb.contacts, sb)  # the raised cohesion, as the next step sees it
        assert B.held_at_limit(rb.contacts, rb.r, c, bonded, np.full(len(rb.contacts), 0.4)).size == 0


def test_hold_needs_a_breakable_grain_and_a_valid_scale():
    g = [random_grain(1, d=0.02), random_grain(2, d=0.02).transformed(translation=(0.05, 0, 0))]
    with pytest.raises(BondError, match="grain 1 is not breakable"):
        grain_model(g, [True, False], hold=[False, True])
    with pytest.raises(BondError, match="grain 0 is not breakable"):   # also when no grain has bonds
        grain_model(g, False, hold=[True, False])
    model, _ = grain_model(g, [True, False], hold=[True, False])
    assert model.bonds.hold is not None and model.bonds.hold.all()
    with pytest.raises(BondError, match="hold factor"):
        grain_model(g, True, hold=[False, True], hold_factor=1.0)
    model, _ = grain_model(g, True, hold=[False, True])
    assert model.bonds.hold.any() and not model.bonds.hold.all()
    st = initial_state(model)
    st.bond_state.scale = np.full(3, 10.0)
    with pytest.raises(ModelError, match="bond_state/scale"):
        Simulation(model, st)


def test_gamma_summary_of_the_paired_control():
    rows = [{"E_rupt": 0.5, "E_rupt_ledger": 0.0, "dS": 0.002, "gamma": 250.0, "gamma_ledger": 0.0,
             "E_rupt_paired": 0.02, "dS_paired": 0.002},
            {"E_rupt": -0.3, "E_rupt_ledger": 0.0, "dS": 0.004, "gamma": -75.0, "gamma_ledger": 0.0,
             "E_rupt_paired": 0.05, "dS_paired": 0.004},
            {"E_rupt": 0.1, "E_rupt_ledger": 0.0, "dS": 0.0, "gamma": None, "gamma_ledger": None,
             "E_rupt_paired": 0.0, "dS_paired": 0.0}]
    g = gamma_summary(rows)
    assert g["paired_runs"] == 2
    assert g["gamma_paired_mean"] == pytest.approx(11.25)
    assert g["gamma_paired_std"] == pytest.approx(np.std([10.0, 12.5], ddof=1))
    assert g["gamma_paired_fit"] == pytest.approx((0.02 * 0.002 + 0.05 * 0.004) / (0.002 ** 2 + 0.004 ** 2))
    assert np.isnan(gamma_summary(rows[:1] and [dict(rows[0], E_rupt_paired=None)])["gamma_paired_mean"])


def test_raised_cohesion_survives_a_checkpoint(runs, tmp_path):
    _, held, out = runs
    st = out[-1][2]
    path = Simulation(held, st.copy()).save_checkpoint(tmp_path / "held.h5")
    back = Simulation.resume(path, held).state.bond_state
    np.testing.assert_array_equal(back.scale, st.bond_state.scale)
    np.testing.assert_array_equal(back.intact, st.bond_state.intact)
