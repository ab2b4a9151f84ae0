"""The largest time step the oedometer's results allow: each dt against the reference run.

    python benchmarks/dt_study.py [--grains 60] [--strain 0.03] [--dts 2e-4 5e-4 1e-3 2e-3]
                                  [--forms unbreakable breakable] [--tol 1e-4] [--box SIDE] [--sample FILE]
                                  [--drives constant inertial] [--seeds 0 1 2] [--tols 1e-4 1e-3]
                                  [--write-docs]

The sample (made once, ``benchmarks/out/dt_study_sample_<N>.h5``, 0.2 s of settling, or
``--sample``) is compressed to ``--strain`` at the default drive (0.01 m/s) in each form: the
reference with the explicit machine spring at the first dt, then the implicit spring
(``plate_spring="implicit"``) at every dt, the first included (the spring's treatment alone).
Per run: steps, wall time and its solve share, the ledger closure, steps not converged, the
strain reached, and against the reference: the e-log sigma curve as e at sigma_v = 10 kPa,
100 kPa and 1 MPa (at a jam the strain stands still while the stress climbs, so sigma_v at a
strain is ill-posed there), and W_ext, dS and the faces broken at 2/3 of the strain the
reference's plate reached (a jammed rigid sample stops short of the drive's ``--strain``). The figure that matters is
the wall time to the same strain at the same accuracy (the last column, against the
reference's).

``--reuse exact refine``: every implicit run of the breakable form once per ``factor_reuse``.
``--tols``: every implicit run once per solver tolerance (the reference's is ``--tol``); the
section written is then ``tol_study`` (``tol_study_seeds`` with several seeds).
``--reference-dt``: the reference's dt when it is not among ``--dts``. ``--drives constant inertial``: every implicit run once per drive (``drive="inertial"``: the
inertial-number servo, faster once the sample carries load). ``--seeds``: one sample per seed
(``benchmarks/out/dt_study_sample_<N>_box<L>_s<seed>.h5`` beyond seed 0), the table per seed,
then a summary: for each setting and figure, the largest difference to the same seed's
reference over the seeds, in units of the reference's seed-to-seed spread (the standard
deviation over the seeds): a setting whose figures all stay within 1 moves no result beyond
the spread.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from lcpgrain.scenes import oedometer as oed  # noqa: E402


def _sample(grains: int, box: float | None, path: Path | None, seed: int = 0):
    if path is not None:
        return oed.load_sample(path)
    side = oed.default_box_side(grains) if box is None else box
    path = HERE / "out" / (f"dt_study_sample_{grains}_box{side:.4g}" + (f"_s{seed}" if seed else "") + ".h5")
    if path.exists():
        return oed.load_sample(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    s = oed.make_sample(grains, seed=seed, box=(side, side), settle_time=0.2)
    s.save(path)
    return oed.load_sample(path)


def _rel(x: float, ref: float) -> str:
    if not (np.isfinite(x) and np.isfinite(ref)) or ref == 0:
        return "   n/a"
    return f"{100 * (x - ref) / abs(ref):+6.1f}%"


#: the e-log sigma curve is read as e at these plate stresses (Pa): at a jam the strain stands still while
#: the stress climbs, so sigma_v at a given strain is ill-posed there and e at a given stress is not
STRESSES = (1e4, 1e5, 1e6)


def _e_at_stress(c: dict, sigma: float) -> float:
    """e at the first record whose sigma_v, averaged over 5 records (the plate force is noisy), reaches ``sigma``."""
    sv = np.asarray(c["sigma_v"], dtype=float)
    if sv.size == 0:
        return float("nan")
    avg = np.convolve(sv, np.ones(5) / 5, mode="same")
    hit = np.flatnonzero(avg >= sigma)
    return float(c["e"][hit[0]]) if hit.size else float("nan")


def _at_strain(c: dict, key: str, eps: float) -> float:
    """Curve ``key`` at the first record whose strain reaches ``eps`` (nan if none does)."""
    hit = np.flatnonzero(np.asarray(c["strain"]) >= eps)
    return float(c[key][hit[0]]) if hit.size else float("nan")


def _figures(c: dict, eps: float) -> dict:
    """The compared figures of a run: e at :data:`STRESSES`, and W_ext, dS, faces at strain ``eps``."""
    out = {f"e@{sig / 1e3:g}kPa": _e_at_stress(c, sig) for sig in STRESSES}
    out["W_ext"] = _at_strain(c, "W_ext", eps)
    out["dS"] = _at_strain(c, "dS", eps)
    out["faces"] = _at_strain(c, "bonds_broken", eps)
    return out


def _table(form: str, out: list, a, sample) -> dict:
    """Print one seed's table; returns {setting: figures}."""
    ref = out[0][3]
    reached = float(min(a.strain, ref.curves["strain"][-1]))     # a jammed rigid sample stops short of the drive
    eps = 2 * reached / 3
    print(f"\n{form}, sample e0 {sample.e0:.3f}: reference = explicit spring, constant drive, dt {out[0][2]:g} s; "
          f"plate strain reached {100 * reached:.3g} %; W_ext, dS and faces at {100 * eps:.3g} %")
    figs = {}
    for spring, drive, dt, r in out:
        figs[(spring, drive, dt)] = {**_figures(r.curves, eps), "wall": r.summary["wall_s"],
                                     "steps": r.summary["steps"], "closure": r.summary["ledger_closure"]}
    names = [k for k in figs[(out[0][0], out[0][1], out[0][2])] if k not in ("wall", "steps", "closure")]
    print(f"{'spring':9} {'drive':15} {'dt s':>7} {'steps':>6} {'wall s':>8} {'solve':>6} {'closure':>8} {'ovl %':>6} {'gain J':>7} {'n.c.':>4} "
          f"{'strain':>7} | " + " ".join(f"{n:>10}" for n in names) + f" | {'time/ref':>8}")
    f0 = figs[(out[0][0], out[0][1], out[0][2])]
    for spring, drive, dt, r in out:
        sm, f = r.summary, figs[(spring, drive, dt)]
        solve = sm["times"].get("solve", 0.0) / max(sm["wall_s"], 1e-300)
        cells = []
        for n in names:
            if r is ref:
                cells.append(f"{f[n]:10.4g}")
            elif n.startswith("e@"):
                cells.append(f"{f[n] - f0[n]:+10.1e}")
            else:
                cells.append(_rel(f[n], f0[n]).rjust(10) if f0[n] else f"{f[n]:10.4g}")
        print(f"{spring:9} {drive:15} {dt:7.0e} {sm['steps']:6d} {sm['wall_s']:8.1f} {100 * solve:5.0f}% "
              f"{sm['ledger_closure']:8.1e} {100 * r.scalars()['overlap_max']:6.2g} {sm['shock_gain_J']:7.2g} {sm['steps_not_converged']:4d} {100 * r.curves['strain'][-1]:6.3g}% | "
              + " ".join(cells) + f" | {sm['wall_s'] / ref.summary['wall_s']:8.2f}")
    print("(e at a plate stress: the reference's value, then the difference; W_ext (J), dS (m^2) and faces: the "
          "reference's, then the relative difference, or the value where the reference's is 0; ovl %: the deepest "
          "interpenetration met, in % of the pair's smaller radius; gain J: minus the negative part of Moreau's shock term, summed)")
    return figs


def _spread_summary(form: str, per_seed: list) -> None:
    """Each setting's largest difference to its seed's reference, in units of the reference's spread."""
    settings = list(per_seed[0])
    ref = settings[0]
    labels = [k for k in per_seed[0][ref] if k not in ("wall", "steps", "closure")]
    vals = [np.array([f[ref][k] for f in per_seed]) for k in labels]
    spread = np.array([np.std(v[np.isfinite(v)], ddof=1) if np.isfinite(v).sum() > 1 else np.nan for v in vals])
    print(f"\n{form}, {len(per_seed)} seeds: largest |difference to the seed's reference| / the reference's "
          f"seed-to-seed std (<= 1: within the spread); wall time and steps summed over the seeds")
    print(f"{'setting':28} " + " ".join(f"{lab:>9}" for lab in labels) + f" | {'worst':>6} {'steps':>7} "
          f"{'wall s':>8} {'time/ref':>8}")
    ref_wall = sum(f[ref]["wall"] for f in per_seed)
    print(f"{'reference (its std)':28} " + " ".join(f"{x:9.3g}" for x in spread) + f" | {'':6} "
          f"{sum(f[ref]['steps'] for f in per_seed):7d} {ref_wall:8.1f} {1.0:8.2f}")
    for st in settings[1:]:
        with np.errstate(divide="ignore", invalid="ignore"):
            diffs = np.array([[abs(f[st][k] - f[ref][k]) for f in per_seed] for k in labels])
            d = np.array([np.nanmax(x) if np.isfinite(x).any() else np.nan for x in diffs])
            u = np.where(spread > 0, d / spread, np.where(d == 0, 0.0, np.inf))
            u[~np.isfinite(spread) | ~np.isfinite(d)] = np.nan
        wall = sum(f[st]["wall"] for f in per_seed)
        print(f"{st[0] + ' ' + st[1] + ' ' + format(st[2], 'g'):28} " + " ".join(f"{x:9.2f}" for x in u)
              + f" | {np.nanmax(u) if np.isfinite(u).any() else np.nan:6.2f} {sum(f[st]['steps'] for f in per_seed):7d} {wall:8.1f} "
              f"{wall / ref_wall:8.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--grains", type=int, default=60)
    p.add_argument("--strain", type=float, default=0.03)
    p.add_argument("--dts", type=float, nargs="+", default=[2e-4, 5e-4, 1e-3, 2e-3])
    p.add_argument("--reference-dt", type=float, default=None,
                   help="the reference's dt (explicit spring, constant drive), default the first of --dts")
    p.add_argument("--forms", nargs="+", choices=("unbreakable", "breakable"), default=["unbreakable", "breakable"])
    p.add_argument("--drives", nargs="+", choices=("constant", "inertial"), default=["constant"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--reuse", nargs="+", choices=("exact", "refine"), default=["exact"],
                   help="the implicit runs' factor_reuse (breakable form); the reference's is exact")
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--tols", type=float, nargs="+", default=None,
                   help="the implicit runs' solver tolerances (default: --tol)")
    p.add_argument("--box", type=float, default=None, help="box side, m (default 0.30 (N / 850)^(1/3))")
    p.add_argument("--sample", type=Path, default=None)
    a = p.parse_args(argv)
    if a.sample is not None and len(a.seeds) > 1:
        p.error("--sample is one sample: give one --seeds")
    samples = {seed: _sample(a.grains, a.box, a.sample, seed) for seed in a.seeds}
    for seed, sample in samples.items():
        print(f"sample (seed {seed}): {sample.n_grains} grains, box {sample.box[0] * 100:.3g} cm, H0 "
              f"{sample.height * 100:.3g} cm, e0 {sample.e0:.3f}")
    print(f"to {a.strain * 100:g} % strain at 0.01 m/s (the servo's least speed), tol {a.tol:g}")
    for form in a.forms:
        ref_dt = a.dts[0] if a.reference_dt is None else a.reference_dt
        reuse = a.reuse if form == "breakable" else ["exact"]
        tols = a.tols or [a.tol]
        runs = [("explicit", "constant", ref_dt, "exact", a.tol)] + [("implicit", d, dt, u, t) for dt in a.dts
                                                                     for d in a.drives for u in reuse for t in tols]
        per_seed = []
        for seed, sample in samples.items():
            out = []
            for spring, drive, dt, u, t in runs:
                r = oed.oedometer(sample, form == "breakable", strain=a.strain, dt=dt, tol=t,
                                  plate_spring=spring, drive=drive, factor_reuse=u,
                                  record_every=max(1, int(round(2e-3 / dt))))
                label = drive + ("+refine" if u == "refine" else "") + (f" tol {t:g}" if a.tols else "")
                out.append((spring, label, dt, r))
                print(f"  [{form} seed {seed}] {spring} {drive} {u} dt {dt:g} tol {t:g}: {r.summary['steps']} steps, "
                      f"{r.summary['wall_s']:.1f} s", file=sys.stderr, flush=True)
            per_seed.append(_table(form + (f" seed {seed}" if len(samples) > 1 else ""), out, a, sample))
        if len(per_seed) > 1:
            _spread_summary(form, per_seed)
    return 0


if __name__ == "__main__":
    import _docs

    # one seed: section dt_study; several: dt_study_seeds (both kept)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--seeds", type=int, nargs="+", default=[0])
    pre.add_argument("--tols", type=float, nargs="+", default=None)
    known = pre.parse_known_args()[0]
    stem = "tol_study" if known.tols else "dt_study"
    several = len(known.seeds) > 1
    sys.exit(_docs.run(main, page="docs/studies/oedometer.md",
                       name=stem + "_seeds" if several else (None if stem == "dt_study" else stem)))
