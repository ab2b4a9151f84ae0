"""``lcpgrain oedometer`` (oedometric compression of a sample) and ``lcpgrain gamma`` (the Gamma protocol)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from lcpgrain.cli.common import (CliError, add_checkpoint_options, check_bond_modulus, check_checkpoint_every,
                                 check_out_file, checkpoint_file, checkpoint_prefix, nan_to_none,
                                 remove_checkpoints, say_interrupted)
from lcpgrain.interrupt import Interrupted, stop_requested
from lcpgrain.io.atomic import write_bytes_atomically

__all__ = ["add_oedometer_parsers"]


def _sample_for(args):
    """The sample of ``args``: read from its file, made and saved first when there is none.

    A new sample is read back from its file too: the file holds the grains as fitted
    rigid motions of their seeds' shapes, which differ from the settled ones in the last
    bits, so a run that made the sample and the later runs (``--resume``, whose
    checkpoint is checked against the model's exact bits) use the same grains.
    """
    from lcpgrain.scenes.oedometer import default_box_side, load_sample, make_sample

    if args.grains < 1:
        raise CliError(f"--grains must be >= 1, got {args.grains}")
    side = args.box if args.box is not None else default_box_side(args.grains)
    if not (np.isfinite(side) and side > 0):
        raise CliError(f"--box must be > 0, got {side!r}")
    path = Path(args.sample) if args.sample else Path("out/oedometer") / f"sample_n{args.grains}_s{args.seed}.h5"
    if path.exists():
        smp = load_sample(path)
        if smp.n_grains != args.grains:
            raise CliError(f"{path}: the sample has {smp.n_grains} grains, --grains asks {args.grains}")
        return smp, path
    smp = make_sample(args.grains, seed=args.seed, box=(side, side), progress=not args.json)
    smp.save(path)
    return load_sample(path), path


def _oed_kwargs(args) -> dict:
    for name in ("strain", "velocity", "dt", "tol"):
        v = getattr(args, name)
        if not (np.isfinite(v) and v > 0):
            raise CliError(f"--{name} must be > 0, got {v!r}")
    if not args.strain < 1:
        raise CliError(f"--strain must be < 1, got {args.strain!r}")
    check_bond_modulus(args)
    kw = {"strain": args.strain, "velocity": args.velocity, "dt": args.dt, "tol": args.tol, "solver": args.method,
          "mu_wall": args.mu_wall, "record_every": args.record_every}
    if args.plate_spring != "explicit":
        kw["plate_spring"] = args.plate_spring
    if args.machine_stiffness is not None:
        if not (np.isfinite(args.machine_stiffness) and args.machine_stiffness > 0):
            raise CliError(f"--machine-stiffness must be > 0, got {args.machine_stiffness!r}")
        kw["machine_stiffness"] = args.machine_stiffness
    if not (0.0 <= args.overlap_correction <= 1.0):
        raise CliError(f"--overlap-correction must be in [0, 1], got {args.overlap_correction!r}")
    if args.overlap_correction:
        kw["overlap_correction"] = args.overlap_correction
    if args.drive != "constant":
        kw["drive"] = args.drive
    if args.factor_reuse != "exact":
        kw["factor_reuse"] = args.factor_reuse
    if args.step_time_limit is not None:
        if not (np.isfinite(args.step_time_limit) and args.step_time_limit > 0):
            raise CliError(f"--step-time-limit must be > 0, got {args.step_time_limit!r}")
        kw["step_time_limit"] = args.step_time_limit
    for name in ("inertial_number", "max_velocity"):
        v = getattr(args, name)
        if v is not None:
            if not (np.isfinite(v) and v > 0):
                raise CliError(f"--{name.replace('_', '-')} must be > 0, got {v!r}")
            kw[name] = v
    if args.max_stress is not None:
        if not (np.isfinite(args.max_stress) and args.max_stress >= 0):
            raise CliError(f"--max-stress must be >= 0 (0: no stress stop), got {args.max_stress!r}")
        kw["max_stress"] = args.max_stress if args.max_stress > 0 else None
    if np.isfinite(args.bond_modulus):
        kw["bond_modulus"] = args.bond_modulus
    return kw


def _gamma_arg(text: str) -> tuple[float, float]:
    """(mean, std) N/m from ``--gamma``: 'G', 'G,STD' or a `lcpgrain gamma` JSON file."""
    path = Path(text)
    if path.suffix == ".json" or path.exists():
        try:
            d = json.loads(path.read_text())
            g, sd = float(d["gamma_mean"]), float(d.get("gamma_std") or 0.0)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CliError(f"--gamma {text}: not a `lcpgrain gamma` result ({type(exc).__name__}: {exc})") from None
    else:
        try:
            parts = [float(x) for x in text.split(",")]
        except ValueError:
            raise CliError(f"--gamma must be a value in N/m, 'MEAN,STD' or a JSON file, got {text!r}") from None
        if len(parts) not in (1, 2):
            raise CliError(f"--gamma must be a value in N/m, 'MEAN,STD' or a JSON file, got {text!r}")
        g, sd = parts[0], (parts[1] if len(parts) == 2 else 0.0)
    if not (np.isfinite(g) and np.isfinite(sd) and sd >= 0):
        raise CliError(f"--gamma {text}: Gamma must be finite and its std >= 0, got {g!r}, {sd!r}")
    return g, sd


def _oedometer_cmd(args) -> int:
    from lcpgrain.scenes.oedometer import OedometerError, energy_split, oedometer, plot_energy_split, plot_oedometer, save_result

    kw = _oed_kwargs(args)
    check_checkpoint_every(args)
    gam = _gamma_arg(args.gamma) if args.gamma is not None else None
    if gam is not None and (args.breakable or args.unbreakable):
        raise CliError("--gamma needs both forms (leave out --breakable / --unbreakable)")
    out = Path(args.out) if args.out else None
    if out is not None:
        check_out_file(args.out)
    prefix, default_ck = checkpoint_prefix(args, out, fallback="out/oedometer/checkpoint")
    forms = {"breakable": True, "unbreakable": False}
    if args.breakable:
        forms = {"breakable": True}
    elif args.unbreakable:
        forms = {"unbreakable": False}
    results, cks = {}, []
    try:
        smp, spath = _sample_for(args)
        for name, flag in forms.items():
            if stop_requested():
                break
            ck = checkpoint_file(prefix, name, cks)
            results[name] = oedometer(smp, flag, progress=not args.json, checkpoint=ck, resume=args.resume,
                                      checkpoint_every=args.checkpoint_every, **kw)
    except OedometerError as exc:
        raise CliError(str(exc)) from None
    reason = stop_requested()
    if reason is not None and not results:
        raise Interrupted(reason, "the sample's loading")
    interrupted = reason is not None and (len(results) < len(forms)
                                          or any(r.summary["interrupted"] for r in results.values()))
    if out is not None:
        save_result(results, out, params={**kw, "grains": args.grains, "seed": args.seed, "sample": str(spath),
                                          "interrupted": interrupted})
        plot_oedometer(results, out.with_suffix(""))
    rows = {}
    for name, res in results.items():
        sc = res.scalars()
        sc.pop("times", None)
        rows[name] = nan_to_none(sc)
    if interrupted:
        steps = ", ".join(f"{n} at step {r.summary['steps']}" for n, r in results.items())
        where = f"partial results in {out}" if out is not None else "nothing written (no --out)"
        more = f"; --resume continues from {prefix}.*.h5" if prefix else ""
        say_interrupted(args, reason, f"{steps}; {where}{more}")
    elif default_ck:
        remove_checkpoints(cks)
    from lcpgrain.scenes.oedometer import OVERLAP_WARN

    for name, sc in rows.items():
        ov = sc.get("overlap_max")
        if ov is not None and ov > OVERLAP_WARN:
            print(f"lcpgrain oedometer: warning: {name}: grains interpenetrate by up to {100 * ov:.0f} % of a radius "
                  f"(above {100 * OVERLAP_WARN:g} %): not rigid grains; tighten --tol or --dt", file=sys.stderr)
    if args.json:
        if len(forms) == 1:
            row = rows[next(iter(forms))]
            row["interrupted"] = bool(interrupted)
        else:
            row = {**rows, "interrupted": True} if interrupted else rows
        print(json.dumps(row, default=float))
    else:
        for name, sc in rows.items():
            print(f"{name}: {sc['n_grains']} grains, {sc['n_bodies']} bodies, e0 {sc['e0']:.3f} -> {sc['e_final']:.3f}, "
                  f"sigma_v max {sc['sigma_v_max'] / 1e3:.3g} kPa, W_ext {sc['W_ext']:.4g} J, E_rupt "
                  f"{sc['E_rupt_ledger']:.3g} J, dS {sc['dS'] * 1e4:.3g} cm^2, I max {sc['inertial_number_max']} "
                  f"(I > 1e-3 up to sigma_v {sc['quasi_static_above']:.3g} Pa), "
                  f"overlap max {100 * sc['overlap_max']:.2g} % of a radius, negative shock work "
                  f"{sc['shock_gain_J']:.3g} J in {sc['shock_gain_steps']} steps, "
                  f"{sc['steps']} steps of {sc['dt']:g} s, {sc['wall_s']:.1f} s ({sc['wall_loading_s']:.1f} s loading), "
                  f"stopped by {sc['stop']}")
        if out is not None:
            print(f"results: {out}; figures {out.with_suffix('')}_*.png")
    if gam is not None and len(results) == 2:
        sp = energy_split(results["breakable"], results["unbreakable"], *gam)
        if out is not None:
            plot_energy_split(sp, out.with_name(f"{out.stem}_split.png"))
        if not args.json:
            fs, fr = sp["fit_surf"], sp["fit_redist"]
            # the differential needs the unbreakable run at that strain
            k = -1 if sp["last_in_reference"] is None else sp["last_in_reference"]
            print(f"split at Gamma {gam[0]:.4g} +- {gam[1]:.3g} N/m, strain {sp['strain'][k]:.4g}: E_rupt "
                  f"{sp['E_rupt'][k]:.4g} J, E_surf "
                  f"{sp['E_surf'][k]:.4g} J, E_redist {sp['E_redist'][k]:.4g} J; slopes (J per unit strain) "
                  f"E_surf {'-' if fs is None else f'{fs[0]:.4g}'}, E_redist {'-' if fr is None else f'{fr[0]:.4g}'}")
    if interrupted:
        return 130
    return 0 if all(r.summary["stop"] in ("strain", "stress") for r in results.values()) else 2


def _gamma_cmd(args) -> int:
    from lcpgrain.scenes.oedometer import OedometerError, gamma

    kw = _oed_kwargs(args)
    try:
        smp, _ = _sample_for(args)
        res = gamma(smp, runs=args.runs, seed=args.seed, progress=not args.json, paired=not args.no_control,
                    paired_noise=args.control_noise and not args.no_control, **kw)
    except OedometerError as exc:
        raise CliError(str(exc)) from None
    res = nan_to_none(res)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomically(out, json.dumps(res, indent=1, default=float).encode())
    if res["interrupted"]:
        where = f"partial results in {args.out}" if args.out else "nothing written (no --out)"
        say_interrupted(args, stop_requested() or "request",
                         f"{len(res['runs'])} of {res['runs_requested']} runs done; {where}")
    if args.json:
        print(json.dumps(res, default=float))
    else:
        g, sd = res["gamma_mean"], res["gamma_std"]
        print(f"Gamma = {g} +- {sd} N/m (differential, {res['broken_runs']} of {len(res['runs'])} runs broke); "
              f"ledger {res['gamma_ledger_mean']} N/m; noise floor of the differential method (the "
              f"{res['unbroken_runs']} runs that did not break): {res['noise_E']} J, {res['noise_gamma']} N/m")
        if not args.no_control:
            print(f"Gamma against the paired control (the same grain held unbreakable, {res['paired_runs']} runs): "
                  f"{res['gamma_paired_mean']} +- {res['gamma_paired_std']} N/m, slope fit "
                  f"{res['gamma_paired_fit']} +- {res['gamma_paired_fit_se']} N/m"
                  + (f"; its noise (two controls): {res['noise_E_paired']} J, {res['noise_gamma_paired']} N/m"
                     if args.control_noise else ""))
    return 130 if res["interrupted"] else 0



def add_oedometer_parsers(sub) -> None:
    """Add ``oedometer`` and ``gamma`` (the same sample and loading options) to the subcommands ``sub``."""
    for name, fn, hlp in (("oedometer", _oedometer_cmd, "oedometric compression of a breakable and/or unbreakable "
                                                        "sample"),
                          ("gamma", _gamma_cmd, "the Gamma protocol: one breakable grain per run")):
        o = sub.add_parser(name, help=hlp)
        o.add_argument("--grains", type=int, default=850, help="grains in the sample (default 850)")
        o.add_argument("--seed", type=int, default=0)
        o.add_argument("--box", type=float, default=None, help="box side, m (default 0.30 (N / 850)^(1/3))")
        o.add_argument("--sample", default=None, help="sample file (reused when it exists; default "
                                                      "out/oedometer/sample_n<N>_s<seed>.h5)")
        o.add_argument("--strain", type=float, default=0.2, help="final vertical strain (default 0.2)")
        o.add_argument("--velocity", type=float, default=0.01, help="plate drive speed, m/s (default 0.01)")
        o.add_argument("--dt", type=float, default=2e-4, help="time step, s (default 2e-4)")
        o.add_argument("--plate-spring", choices=("explicit", "implicit"), default="explicit",
                       help="the machine spring in the step: explicit (default; dt < sqrt(m/k)) or implicit "
                            "(in the plate's iteration mass: any dt)")
        o.add_argument("--machine-stiffness", type=float, default=None,
                       help="the machine spring's stiffness, N/m (default 1e7; a jammed sample compresses it "
                            "by F/k, which a collapse releases)")
        o.add_argument("--overlap-correction", type=float, default=0.0,
                       help="fraction of the grains' overlaps removed per step by a position correction "
                            "(default 0: none; Model.overlap_correction)")
        o.add_argument("--drive", choices=("constant", "inertial"), default="constant",
                       help="the plate's drive: constant speed (default) or the inertial-number servo (faster once "
                            "the sample carries load, I held at --inertial-number)")
        o.add_argument("--inertial-number", type=float, default=None,
                       help="the servo's bound on I (default 1e-3, quasi-static)")
        o.add_argument("--max-velocity", type=float, default=None,
                       help="the servo's largest drive speed, m/s (default 100 x --velocity)")
        o.add_argument("--max-stress", type=float, default=None,
                       help="stress stop: the run ends when sigma_v reaches it, Pa (default 1e7; 0: none)")
        o.add_argument("--factor-reuse", choices=("exact", "refine"), default="exact",
                       help="breakable grains: reuse a grain's factorisation while its W_FF is unchanged to 1e-13 "
                            "(default), or within 1e-7 with every solve refined against the true W_FF (fewer "
                            "factorisations, the same condensed problem)")
        o.add_argument("--step-time-limit", type=float, default=None,
                       help="wall-time cap of each step's solve, s (default none): a step that reaches it ends "
                            "not converged (counted); the run is then not reproducible from that step on")
        o.add_argument("--tol", type=float, default=1e-6, help="solver tolerance (default 1e-6, from "
                                                               "verification/results_vs_cost.py)")
        o.add_argument("--method", default="auto", help="solver (default auto)")
        o.add_argument("--mu-wall", type=float, default=0.0, help="wall friction (default 0)")
        o.add_argument("--bond-modulus", type=float, default=float("inf"),
                       help="bond modulus E_b, Pa (default inf: the study's rigid bonds; finite: elastic bonds)")
        o.add_argument("--record-every", type=int, default=10, help="steps between records (default 10)")
        o.add_argument("--out", default=None, help="results file (HDF5 for oedometer, JSON for gamma)")
        o.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
        if name == "oedometer":
            grp = o.add_mutually_exclusive_group()
            grp.add_argument("--breakable", action="store_true", help="only the breakable sample")
            grp.add_argument("--unbreakable", action="store_true", help="only the unbreakable sample")
            add_checkpoint_options(o, "checkpoint file prefix (default: beside --out, F.h5 -> "
                                       "F.checkpoint.<form>.h5; with --resume and no --out, out/oedometer/checkpoint)")
            o.add_argument("--gamma", default=None,
                           help="Gamma for the surface / redistribution split (both forms): a value in N/m, "
                                "'MEAN,STD', or the JSON file of `lcpgrain gamma --out`")
        else:
            o.add_argument("--runs", type=int, default=11, help="runs, each with one breakable grain (default 11)")
            o.add_argument("--no-control", action="store_true",
                           help="leave out the paired control (the same grain held unbreakable; up to twice the "
                                "cost): only the study's differential against the all-unbreakable sample")
            o.add_argument("--control-noise", action="store_true",
                           help="a second control per broken run (another cohesion factor on the held bonds): "
                                "the noise of the paired method")
        o.set_defaults(fn=fn, interruptible=True)
