"""Oedometric compression of a granular sample, breakable or not, and the Gamma protocol.

The study's main experiment: a sample of N convex grains (default 850) in a box of
30 x 30 cm, compressed by a top plate between fixed lateral walls. One stage per module:

- :mod:`~lcpgrain.scenes.oedometer.sample`: the sample. :func:`make_sample` packs the
  grains without overlaps (:func:`lcpgrain.scenes.packing.pack_grains`; grain size d =
  the largest vertex-to-vertex dimension, default 4.6 cm) and lets them settle under
  gravity as unbreakable bodies (``settle_time``, default 0.2 s), so that the loading
  starts from a deposited, touching packing. The same geometric sample serves both forms:
  each grain is one rigid body (unbreakable) or its tetrahedra bonded by the cohesive
  Mohr-Coulomb law (breakable), or any mix. :meth:`OedometerSample.save` and
  :func:`load_sample` store and reload it (HDF5, :data:`SAMPLE_SCHEMA`).
- :mod:`~lcpgrain.scenes.oedometer.loading`: the test. The top plate (mass
  ``plate_mass``) is driven down through a stiff spring (``machine_stiffness``) whose far
  end moves at ``velocity``: the strain rate is imposed up to the machine's compliance (a
  kinematic rigid plate on a jammed rigid packing would be an infeasible constraint).
  Stress control: ``stress`` (Pa) applies a constant force stress x A instead. Lateral
  walls and floor are fixed; ``mu_wall`` is their friction. Recorded every
  ``record_every`` steps: time, plate travel, strain = travel / H0, sigma_v = R_sup / A
  (the grains' force on the plate over the box section), void ratio e = A H / V_s - 1
  (H the plate height), W_ext = sum R_sup du (the plate's work on the sample), the ledger
  terms (E_rupt, E_fric, E_shock, dK, closure), dS, broken bonds and the inertial number
  I = strain rate x d_mean x sqrt(rho / sigma_v) (GDR MiDi 2004), below
  :data:`I_QUASI_STATIC` for a quasi-static test. :func:`oedometer`, :func:`save_result`
  (HDF5, :data:`RESULT_SCHEMA`).
- :mod:`~lcpgrain.scenes.oedometer.gamma_protocol`: Gamma, the breakage energy per crack
  area (:func:`gamma`). The same sample with ONE random grain breakable and all others
  unbreakable; ``runs`` runs on different grains; per run E_rupt by the differential
  method (:func:`differential_gamma`: W_ext of the all-unbreakable run minus W_ext of the
  run, at the same strain), the ledger's cohesion work E_rupt_ledger and the crack area
  dS; Gamma = E_rupt / dS (the free surface created is 2 dS). The paired control
  (``paired``, default) runs each run whose grain broke again with that grain's bonds held
  (:attr:`lcpgrain.dynamics.bonds.BondTable.hold`): the same run, step for step, until the
  first bond breaks, so the difference holds no divergence from before the breakage
  (against the all-unbreakable sample the grain is another body, and the two runs part
  from the first step; docs/tuning.md, "Scenes"). :func:`energy_split` splits the breakage
  energy into surface and redistribution energy.
- :mod:`~lcpgrain.scenes.oedometer.plots`: the figures (:func:`plot_oedometer`,
  :func:`plot_energy_split`).
"""
from lcpgrain.scenes.oedometer.gamma_protocol import (NOISE_HOLD_FACTOR, GammaRun, at_strain, differential_curve,
                                                      differential_gamma, energy_split, gamma, gamma_run,
                                                      gamma_summary)
from lcpgrain.scenes.oedometer.loading import (I_QUASI_STATIC, OVERLAP_WARN, RESULT_SCHEMA, OedometerResult,
                                               loading_model, oedometer, save_result)
from lcpgrain.scenes.oedometer.plots import plot_energy_split, plot_oedometer
from lcpgrain.scenes.oedometer.sample import (SAMPLE_SCHEMA, OedometerError, OedometerSample, box_walls,
                                              default_box_side, load_sample, make_sample, sample_at)

__all__ = ["OedometerError", "OedometerSample", "OedometerResult", "GammaRun", "SAMPLE_SCHEMA", "RESULT_SCHEMA",
           "NOISE_HOLD_FACTOR", "I_QUASI_STATIC", "OVERLAP_WARN", "make_sample", "load_sample", "sample_at", "box_walls",
           "default_box_side", "loading_model", "oedometer", "save_result", "at_strain", "differential_gamma",
           "differential_curve", "gamma", "gamma_summary", "energy_split", "gamma_run", "plot_oedometer",
           "plot_energy_split"]
