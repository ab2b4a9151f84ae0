"""Per-step cost of the oedometer at full size (850 grains), breakable and unbreakable.

    python benchmarks/oedometer.py [--grains 850] [--steps 20] [--settle 0.01] [--tol 1e-4] [--cache on|off|both]
                                   [--cache-rtol 1e-13] [--loaded SIGMA [--max-warmup K]] [--preload SIGMA]
                                   [--solver-options KEY=VALUE ...] [--sample FILE]
                                   [--from-checkpoint FILE]

Builds (or reuses, ``benchmarks/out/oedometer_sample_<N>_settle<T>.h5``) the sample,
then runs ``--steps`` loading steps of each form from the same state and
prints, per form: contacts, solver iterations, the time per step broken down
into detection, assembly, solve, update and ledger, the peak memory of the
process, and the projected wall time of a full run to 20 % strain at the
default drive (velocity 0.01 m/s, dt 2e-4 s). The goal: the full
breakable run within 1 hour on this 2-core machine.

``--cache`` (default "on"): the Simulation's
:class:`lcpgrain.solvers.condensed.CondensationCache` (fragment factorisations kept
between steps) on, off, or "both": each form is run twice from the same state,
cache off then on, in the same process (compare the rows: the machine is shared).
For each run whose steps were condensed, a second line gives the condensed
solve's own stages per step (``info["times"]``: fragments = grouping, factor =
fragment condensations, build = condensed problem and merge, coarse, recover,
fix) and the cache's hits (same frames), rotated (reused after fitting the
tangent-frame rotations) and misses (factorised). ``--cache-rtol``: the cache's
reuse tolerance (:class:`lcpgrain.solvers.condensed.CondensationCache`, default
its own, 1e-13, which reproduces the run without the cache; a negative value
stands for None, min(1e-8, 1e-4 tol); "auto" and "refine" as the cache's own values).

``--loaded SIGMA`` (Pa): time the steps of the loaded packing instead: each run first
steps, untimed, until the plate's stress sigma_v reaches SIGMA (at most ``--max-warmup``
steps; the number taken and the stress are printed), then times ``--steps`` steps.
Without it the timed steps are the first of the loading, before the plate reaches the
sample (a lower bound of the cost).

``--preload SIGMA`` (Pa): both forms start from the packing the unbreakable loading
reaches at sigma_v = SIGMA (:func:`lcpgrain.scenes.oedometer.sample_at`; made once, then
kept as ``<sample>_preload<SIGMA>_v<V>_dt<DT>_tol<TOL>_<METHOD>.h5``; a warm-up that
stops at ``--max-warmup`` below SIGMA is an error, nothing saved). The breakable form then starts loaded, with every
bond intact and no contact force: with ``--loaded`` its warm-up only winds the machine
spring up again (about SIGMA A / 1e7 N/m of plate travel), instead of hundreds of
breakable steps to bring the plate to the jam.

``--sample FILE``: the sample of a study (an :meth:`OedometerSample.save` file) instead of
the benchmark's own. ``--from-checkpoint FILE``: time the steps that follow a checkpoint of
``lcpgrain oedometer --checkpoint`` run on that sample with ``--tol`` (the checkpoint of
the breakable form is ``<name>.breakable.h5``; give one ``--forms``): the run's own loaded
state, bonds broken as they are, with no warm-up. The model is rebuilt here with the
run's defaults and ``--dt``, ``--plate-spring``; a checkpoint of another dt, spring, tol or
method is refused (CheckpointMismatch). The projection then starts from the run's own
figures: its steps and loading wall time so far (the checkpoint's), and the rest of the
travel to 20 % at the checkpoint's drive speed (an ``--drive inertial`` run's servo speed
there; the servo only speeds up as the stress grows, so that is an upper bound on the
steps) at the time per step measured here.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from lcpgrain.dynamics.simulation import Simulation  # noqa: E402
from lcpgrain.cli.sweep import parse_set  # noqa: E402
from lcpgrain.scenes import oedometer as oed  # noqa: E402


def _cache_rtol(text: str):
    """--cache-rtol: 'auto', 'refine' or a float."""
    if text in ("auto", "refine"):
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a float, 'auto' or 'refine', got {text!r}") from None


def _model(smp, flags, a):
    """oedometer()'s loading model with its defaults, at the run's drive, dt, tol and method: (model, plate index)."""
    model, _, kp = oed.loading_model(smp, flags, velocity=a.velocity, dt=a.dt, tol=a.tol, solver=a.method,
                                     C_n=1e6, mu=0.4, mu_wall=0.0, stress=None, machine_stiffness=1e7,
                                     plate_mass=1.0, plate_spring=a.plate_spring)
    return model, kp


def _load_to(sim, kp, smp, sigma, max_steps, label, every):
    """Step until the plate's stress reaches sigma (Pa) or max_steps; prints progress every ``every`` steps.

    Returns (steps, sigma_v reached, strain, wall seconds)."""
    A = smp.box[0] * smp.box[1]
    t1, sig, k = time.perf_counter(), 0.0, 0
    while sig < sigma and k < max_steps:
        rep = sim.step()
        sig = float(rep.wall_impulse[kp, 2] / sim.model.dt) / A
        k += 1
        if k % every == 0:
            print(f"  {label}: step {k}, sigma_v {sig:.3g} Pa, {time.perf_counter() - t1:.0f} s", flush=True)
    return k, sig, (smp.height - float(sim.state.wall_point[kp, 2])) / smp.height, time.perf_counter() - t1


def _preloaded(smp, path, a):
    """The sample where the unbreakable loading leaves it at sigma_v >= a.preload (made once, kept at path)."""
    if path.exists():
        pre = oed.load_sample(path)
        print(f"preloaded sample {path.name}: H {pre.height * 100:.2f} cm, e {pre.e0:.3f}, "
              f"sigma_v {pre.info.get('preload_sigma_v', float('nan')):.3g} Pa")
        return pre
    model, kp = _model(smp, np.zeros(smp.n_grains, dtype=bool), a)
    sim = Simulation(model, keep_history=False)
    k, sig, strain, wall = _load_to(sim, kp, smp, a.preload, a.max_warmup, "preload", 250)
    if sig < a.preload:
        raise SystemExit(f"preload: sigma_v {sig:.3g} Pa after {k} steps (--max-warmup) is below --preload "
                         f"{a.preload:g} Pa: not saved")
    pre = oed.sample_at(smp, model, sim.state, preload_sigma_v=sig, preload_steps=k, preload_strain=strain)
    pre.save(path)
    print(f"preloaded (unbreakable) in {k} steps, {wall:.0f} s: sigma_v {sig:.3g} Pa, strain "
          f"{strain:.4f}, H {pre.height * 100:.2f} cm -> {path.name}", flush=True)
    return pre


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--grains", type=int, default=850)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--settle", type=float, default=0.01, help="settling time of a new sample, s")
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--dt", type=float, default=2e-4)
    p.add_argument("--velocity", type=float, default=0.01)
    p.add_argument("--plate-spring", choices=("explicit", "implicit"), default="explicit")
    p.add_argument("--method", default="auto")
    p.add_argument("--forms", nargs="+", default=["unbreakable", "breakable"])
    p.add_argument("--cache", choices=("on", "off", "both"), default="on",
                   help="the condensation cache between steps (both: a run without, then one with)")
    p.add_argument("--cache-rtol", type=_cache_rtol, nargs="+", default=[None],
                   help="the cache's reuse tolerance: a float (negative: None), auto or refine (default: its own); "
                        "several: one run each, from the same state, in this order")
    p.add_argument("--loaded", type=float, default=None, help="warm up (untimed) until sigma_v >= this, Pa")
    p.add_argument("--max-warmup", type=int, default=5000, help="most untimed warm-up steps of --loaded")
    p.add_argument("--solver-options", nargs="*", default=[], metavar="KEY=VALUE",
                   help="options of the solver method (int, float, bool, None or str values), e.g. anderson=0")
    p.add_argument("--preload", type=float, default=None,
                   help="start both forms from the unbreakable packing loaded to this sigma_v, Pa (kept beside "
                        "the sample)")
    p.add_argument("--sample", type=Path, default=None, help="the sample file of a study (default: the benchmark's own)")
    p.add_argument("--from-checkpoint", type=Path, default=None,
                   help="time the steps after this checkpoint of `lcpgrain oedometer --checkpoint` (one --forms)")
    a = p.parse_args(argv)
    if a.from_checkpoint is not None:
        if a.preload is not None or a.loaded is not None:
            p.error("--from-checkpoint starts from the run's own state: no --preload or --loaded")
        if len(a.forms) != 1:
            p.error("--from-checkpoint holds one form: give one --forms")
        if not a.from_checkpoint.is_file():
            p.error(f"--from-checkpoint: no file {a.from_checkpoint}")
    sopts = parse_set(a.solver_options, "--solver-options")
    import lcpgrain.solvers.condensed as condensed_mod

    solve_condensed = condensed_mod.solve_condensed
    infos = []

    def recording(*args, **kw):  # keep the condensed solve's info (stage times, cache counts)
        res = solve_condensed(*args, **kw)
        infos.append(res.info)
        return res

    condensed_mod.solve_condensed = recording
    path = a.sample or HERE / "out" / f"oedometer_sample_{a.grains}_settle{a.settle:g}.h5"
    t0 = time.perf_counter()
    if a.sample is not None and not path.is_file():
        p.error(f"--sample: no file {path}")
    if path.exists():
        smp = oed.load_sample(path)
        print(f"sample {path.name}: {smp.n_grains} grains, e0 {smp.e0:.3f}, H {smp.height * 100:.1f} cm "
              f"(loaded in {time.perf_counter() - t0:.1f} s)")
    else:
        side = oed.default_box_side(a.grains)
        smp = oed.make_sample(a.grains, seed=0, box=(side, side), settle_time=a.settle, progress=True)
        smp.save(path)
        print(f"sample made: {smp.n_grains} grains, e0 {smp.e0:.3f}, H {smp.height * 100:.1f} cm, "
              f"{smp.info.get('wall_s', 0):.1f} s (packing {smp.info['packing_s']:.1f} s)")
    if a.preload is not None:
        smp = _preloaded(smp, path.with_name(f"{path.stem}_preload{a.preload:g}_v{a.velocity:g}_dt{a.dt:g}_tol{a.tol:g}"
                                             f"_{a.method}.h5"), a)
    steps_full = int(np.ceil(0.2 * smp.height / (a.velocity * a.dt)))
    print(f"a full run to 20 % strain: {steps_full} steps at v = {a.velocity} m/s, dt = {a.dt} s\n")
    print(f"{'form':12s} {'bodies':>7s} {'contacts':>9s} {'iters':>6s} {'err max':>8s} {'detect':>8s} {'assemble':>8s} "
          f"{'solve':>8s} {'update':>8s} {'ledger':>8s} {'total':>8s} {'projected':>10s}")
    runs = [(form, False, None) for form in a.forms if a.cache in ("off", "both")]
    runs += [(form, True, rt) for form in a.forms for rt in a.cache_rtol if a.cache in ("on", "both")]
    runs.sort(key=lambda r: a.forms.index(r[0]))
    for form, use_cache, rt in runs:
        flags = form == "breakable"
        # oedometer()'s loading model and defaults, driven step by step here to time each stage
        model, kp = _model(smp, flags, a)
        cache = use_cache
        if use_cache and rt is not None:
            cache = condensed_mod.CondensationCache(rtol=None if isinstance(rt, float) and rt < 0 else rt)
        if a.from_checkpoint is not None:
            sim = Simulation.resume(a.from_checkpoint, model, condensation_cache=cache, solver_options=sopts)
            strain = (smp.height - float(sim.state.wall_point[kp, 2])) / smp.height
            v_d = float(sim.state.drive(model.walls)[kp, 0])
            done_s = float(sim.checkpoint_extra.get("wall_loading_s", float("nan")))
            steps_left = int(np.ceil(max(0.0, 0.2 - strain) * smp.height / (v_d * a.dt)))
            print(f"{form}: from {a.from_checkpoint.name}, step {sim.state.step}, strain {strain:.4f}, "
                  f"drive {v_d:.4g} m/s, loading so far {done_s:.0f} s; {steps_left} steps to 20 % at that speed")
            sim.times.update(dict.fromkeys(sim.times, 0.0))
        else:
            sim = Simulation(model, keep_history=False, condensation_cache=cache, solver_options=sopts)
        if a.loaded is not None:
            k, sig, strain, wall = _load_to(sim, kp, smp, a.loaded, a.max_warmup, f"{form} warm-up", 50)
            print(f"{form}: {k} warm-up steps in {wall:.0f} s to sigma_v = {sig:.3g} Pa (strain {strain:.4f})")
            sim.times.update(dict.fromkeys(sim.times, 0.0))
        infos.clear()
        its, errs, contacts = [], [], []
        t1 = time.perf_counter()
        for _ in range(a.steps):
            rep = sim.step()
            contacts.append(rep.n_active)
            if rep.solver:
                its.append(rep.solver["iterations"])
                errs.append(rep.solver["error"])
        wall = time.perf_counter() - t1
        T = {k: v / a.steps * 1e3 for k, v in sim.times.items()}
        per = wall / a.steps
        label = form + ("+cache" if use_cache else "") if a.cache == "both" else form
        if use_cache and rt is not None:
            label = f"{label}@{rt}"
        print(f"{label:12s} {model.n:7d} {int(np.median(contacts)):9d} {int(np.median(its)) if its else 0:6d} "
              f"{max(errs) if errs else 0:8.1e} {T['detect']:7.1f}ms {T['assemble']:7.1f}ms {T['solve']:7.1f}ms "
              f"{T['update']:7.1f}ms {T['ledger']:7.1f}ms {per * 1e3:7.1f}ms {per * steps_full / 3600:9.1f}h")
        if a.from_checkpoint is not None:
            total = done_s + per * steps_left
            print(f"  projected full run from the checkpoint: {sim.state.step - a.steps} + {steps_left} steps, "
                  f"{done_s:.0f} s so far + {per * steps_left:.0f} s left = {total:.0f} s ({total / 3600:.2f} h) "
                  f"of loading")
        timed = [i["times"] for i in infos if "times" in i]
        if timed:
            st = {k: sum(t.get(k, 0.0) for t in timed) / a.steps * 1e3
                  for k in ("fragments", "factor", "build", "coarse", "recover", "fix")}
            line = "  condensed per step: " + " ".join(f"{k} {v:.1f}ms" for k, v in st.items())
            cc = [i["cache"] for i in infos if "cache" in i]
            if cc:
                tot = {k: sum(c[k] for c in cc) for k in ("hits", "rotated", "misses")}
                line += f"; cache hits {tot['hits']} rotated {tot['rotated']} misses {tot['misses']}"
            print(line)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if a.from_checkpoint is not None:
        print(f"\npeak memory {peak:.0f} MiB; {a.steps} steps after the checkpoint {a.from_checkpoint}")
    elif a.loaded is None:
        print(f"\npeak memory {peak:.0f} MiB; the first {a.steps} steps of the loading (the plate has not reached "
              "the sample yet: gravity-settled contacts only)")
    else:
        print(f"\npeak memory {peak:.0f} MiB; {a.steps} steps of the loaded packing (after the warm-up above)")
    return 0


if __name__ == "__main__":
    import _docs

    sys.exit(_docs.run(main))
