"""``lcpgrain`` command line.

    lcpgrain solve PROBLEM.hdf5 [--method M] [--tol T] [--max-iter N] [--time-limit S]
                   [--out OUT.hdf5] [--json]
    lcpgrain demo [--bodies N] [--seed S] [--out DIR]
    lcpgrain example NAME [--json] [--param VALUE ...]
    lcpgrain crush [--size D] [--seed S] [--grains N] [--mesh FILE [--mesh-scale F]] [--json] [--out FILE] ...
    lcpgrain oedometer [--grains N] [--breakable | --unbreakable] [--strain E] [--resume] [--json] ...
    lcpgrain gamma [--runs K] [--grains N] [--json] ...
    lcpgrain sweep crushing|gamma ...
    lcpgrain methods

Exit codes: 0 converged (or done), 2 not converged (said so), 1 bad input
(one line on stderr naming the file and the field; usage errors too: an unknown
option, a missing argument, a value that does not parse), 130 interrupted.
Nothing is written when the input is bad (output files are checked first and
written atomically).

Long commands (crush, oedometer, gamma, sweep: ``interruptible`` in their parser
defaults) run in a :func:`lcpgrain.interrupt.graceful_stop` scope: SIGINT or SIGTERM
finishes the step under way, the command writes its partial results and figures,
prints its JSON with ``"interrupted": true`` and exits 130; a second signal aborts.
With ``--out F``, crush and oedometer checkpoint beside it (``F.checkpoint.*.h5``,
removed once the command completes) so that ``--resume`` goes on after a kill -9.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lcpgrain.interrupt import Interrupted, graceful_stop, stop_requested

__all__ = ["main"]


class CliError(Exception):
    """Bad input on the command line: printed as one line, exit 1."""


class _Parser(argparse.ArgumentParser):
    """argparse with lcpgrain's convention for usage errors: one line on stderr, exit 1 (bad input)."""

    def error(self, message):
        self.exit(1, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _checkpoint_file(prefix, tag: str, made: list):
    """``PREFIX.TAG.h5`` (its folder created, the path appended to ``made``), or None without a prefix."""
    if prefix is None:
        return None
    ck = Path(f"{prefix}.{tag}.h5")
    ck.parent.mkdir(parents=True, exist_ok=True)
    made.append(ck)
    return ck


def _check_out(path: str) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    out = Path(path)
    if out.is_dir():
        raise CliError(f"--out {path}: is a directory")
    if not out.parent.is_dir():
        raise CliError(f"--out {path}: folder {str(out.parent)!r} does not exist")


def _check_out_file(path: str) -> None:
    """Refuse an --out that is a directory before any work (its folder is created when written)."""
    if Path(path).is_dir():
        raise CliError(f"--out {path}: is a directory")


def _checkpoint_prefix(args, out: Path | None, fallback: str | None = None) -> tuple[str | None, bool]:
    """(checkpoint prefix or None, whether it is the default one beside --out).

    ``--checkpoint P``: P; else, with ``--out F``, F without its suffix + ".checkpoint"
    (unless ``--no-checkpoint``); else, with ``--resume``, ``fallback``.
    """
    if args.no_checkpoint:
        if args.checkpoint or args.resume:
            raise CliError("--no-checkpoint cannot go with --checkpoint or --resume")
        return None, False
    if args.checkpoint:
        return args.checkpoint, False
    if out is not None:
        return str(out.with_suffix("")) + ".checkpoint", True
    if args.resume:
        if fallback is None:
            raise CliError("--resume needs --out FILE (the checkpoint is beside it) or --checkpoint PREFIX")
        return fallback, False
    return None, False


def _check_checkpoint_every(args) -> None:
    if args.checkpoint_every < 1:
        raise CliError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")


def _remove_checkpoints(paths) -> None:
    """Remove the default checkpoints of a finished command (its results are written)."""
    for p in paths:
        try:
            Path(p).unlink()
        except FileNotFoundError:
            pass


def _say_interrupted(args, reason: str, what: str) -> None:
    print(f"lcpgrain {args.cmd}: interrupted by {reason}: {what}", file=sys.stderr)


def _read(path: str):
    from lcpgrain.io.fclib import read_problem

    return read_problem(path)


def _solve_cmd(args) -> int:
    import lcpgrain
    from lcpgrain.problem import GlobalContactProblem

    if args.out:
        _check_out(args.out)
    problem = _read(args.problem)
    if args.method in ("nsgs", "prox", "auto", "newton"):
        # load the compiled kernels first (numba's disk cache, ~0.2 s) so that wall_s is the solve's
        from lcpgrain.generate import random_local_problem

        lcpgrain.solve(random_local_problem(m=3, seed=0), method=args.method, tol=1e-6)
    t0 = time.perf_counter()
    res = lcpgrain.solve(problem, method=args.method, tol=args.tol, max_iter=args.max_iter,
                         time_limit=args.time_limit)
    wall = time.perf_counter() - t0
    if args.out:
        from lcpgrain.io.fclib import write_problem

        sol = {"r": res.r, "u": res.u}
        if isinstance(problem, GlobalContactProblem):
            sol["v"] = problem.velocity(res.r)
        write_problem(args.out, problem, solution=sol,
                      attrs={"method": res.method, "error": res.error, "error_q": res.error_q,
                             "iterations": res.iterations, "wall_s": res.wall_s})
    if args.json:
        out = {"problem": args.problem, "contacts": problem.m, **res.scalars(),
               "final_method": res.info.get("final_method", res.method)}
        if "phases" in res.info:
            out["phases"] = [[name, status, int(it), float(err) if np.isfinite(err) else None]
                             for name, status, it, err in res.info["phases"]]
        if args.out:
            out["out"] = args.out
        print(json.dumps(out))
    else:
        print(f"{args.problem}: {problem.m} contacts, method {res.method}: {res.status}, "
              f"{res.iterations} iterations, error {res.error:.3e} (||q||-normalised {res.error_q:.3e}), "
              f"wall {res.wall_s * 1e3:.2f} ms (total {wall * 1e3:.1f} ms)")
        if not res.converged:
            print(f"not converged: {res.message}")
        if args.out:
            print(f"wrote {args.out}")
    return 0 if res.converged else 2


def _demo_cmd(args) -> int:
    from lcpgrain.demo import run_demo

    return run_demo(n_bodies=args.bodies, seed=args.seed, out_dir=Path(args.out), study=not args.solver_only)


def _parse_params(pairs: list[str]) -> dict:
    """['--angle', '30', '--mu', '0.2'] -> {'angle': 30.0, 'mu': 0.2} (int, float or str values)."""
    out = {}
    k = 0
    while k < len(pairs):
        key = pairs[k]
        if not key.startswith("--") or k + 1 >= len(pairs):
            raise CliError(f"parameters must be given as --name VALUE pairs, got {' '.join(pairs[k:])!r}")
        val = pairs[k + 1]
        for conv in (int, float):
            try:
                val = conv(val)
                break
            except ValueError:
                continue
        out[key[2:].replace("-", "_")] = val
        k += 2
    return out


def _example_cmd(args) -> int:
    from lcpgrain.scenes.examples import ExampleError, run_example

    params = _parse_params(args.params)
    if "progress" in params:
        raise CliError("parameter --progress is not accepted: progress is shown unless --json is given")
    seed = params.get("seed")
    if seed is not None and (not isinstance(seed, int) or seed < 0):
        raise CliError(f"parameter --seed must be an integer >= 0, got {seed!r}")
    try:
        res = run_example(args.name, progress=not args.json, **params)
    except ExampleError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(res, default=float))
    else:
        print(f"example {res['example']}: {'OK' if res['ok'] else 'NOT OK'}")
        print(f"  expectation: {res['expectation']}")
        print(f"  measured:    {res['measured']}")
        print(f"  steps {res['steps']}, wall {res['wall_s']:.2f} s")
        print("  ledger (J): " + ", ".join(f"{k} {v:.4g}" for k, v in res["ledger"].items()))
    return 0 if res["ok"] else 2


def _nan_to_none(d):
    if isinstance(d, dict):
        return {k: _nan_to_none(v) for k, v in d.items()}
    if isinstance(d, float) and not np.isfinite(d):
        return None
    return d


def _check_bond_modulus(args) -> None:
    if not args.bond_modulus > 0:
        raise CliError(f"--bond-modulus must be > 0 (inf for rigid bonds), got {args.bond_modulus!r}")


#: default grain size of ``lcpgrain crush``, m (a random grain's d; a mesh is rescaled to it unless --mesh-scale)
_CRUSH_SIZE = 0.04


def _mesh_grains(args) -> list:
    """The grains of ``crush --mesh``: one per seed (the seed drives the split's points), warnings on stderr."""
    import warnings

    from lcpgrain.geometry.mesh import MeshWarning, grain_from_mesh

    if args.mesh_scale is not None and args.size is not None:
        raise CliError("--mesh-scale and --size both set the mesh's size: give one (--size D rescales the hull to "
                       "a largest dimension D, --mesh-scale F multiplies the file's coordinates by F)")
    if args.mesh_scale is not None:
        scale = {"scale": args.mesh_scale}
    else:
        scale = {"size": args.size if args.size is not None else _CRUSH_SIZE}
    grains = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MeshWarning)
            for k in range(args.grains):
                grains.append(grain_from_mesh(args.mesh, split=args.split, subgrain_size=args.tetra_size,
                                              seed=args.seed + k, **scale))
    except ImportError as exc:
        raise CliError(str(exc)) from None
    seen = set()
    for w in caught:
        text = str(w.message)
        if isinstance(w.message, MeshWarning) and text not in seen:
            seen.add(text)
            print(f"lcpgrain crush: warning: {text}", file=sys.stderr)
        elif not isinstance(w.message, MeshWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return grains


def _crush_cmd(args) -> int:
    from lcpgrain.scenes.crushing import crush, plot_force_displacement, save_results, write_vtk

    if args.out:
        _check_out_file(args.out)
    _check_checkpoint_every(args)
    prefix, default_ck = _checkpoint_prefix(args, Path(args.out) if args.out else None)
    for name in ("size", "mesh_scale"):
        v = getattr(args, name)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise CliError(f"--{name.replace('_', '-')} must be > 0, got {v!r}")
    if args.mesh_scale is not None and not args.mesh:
        raise CliError("--mesh-scale needs --mesh FILE")
    for name in ("cohesion", "velocity", "dt", "tol", "max_travel"):
        v = getattr(args, name)
        if not (np.isfinite(v) and v > 0):
            raise CliError(f"--{name.replace('_', '-')} must be > 0, got {v!r}")
    if not (np.isfinite(args.friction) and args.friction >= 0):
        raise CliError(f"--friction must be >= 0, got {args.friction!r}")
    if args.grains < 1:
        raise CliError(f"--grains must be >= 1, got {args.grains}")
    if args.tetra_size is not None and not (np.isfinite(args.tetra_size) and args.tetra_size > 0):
        raise CliError(f"--tetra-size must be > 0, got {args.tetra_size!r}")
    _check_bond_modulus(args)
    mesh_grains = _mesh_grains(args) if args.mesh else None
    size = args.size if args.size is not None else _CRUSH_SIZE
    params = {"size": size if mesh_grains is None else mesh_grains[0].d, "cohesion": args.cohesion,
              "friction": args.friction, "velocity": args.velocity,
              "dt": args.dt, "tol": args.tol, "max_travel": args.max_travel, "split": args.split,
              "subgrain_size": args.tetra_size, "solver": args.method, "bond_modulus": args.bond_modulus}
    extra = {} if mesh_grains is None else {"mesh": str(args.mesh), "mesh_scale": args.mesh_scale}
    results, cks = [], []
    for k in range(args.grains):
        if stop_requested():
            break
        ck = _checkpoint_file(prefix, f"grain_{args.seed + k}", cks)
        try:
            res = crush(seed=args.seed + k, progress=not args.json, frame_every=args.frame_every if args.vtk else 0,
                        grain=None if mesh_grains is None else mesh_grains[k], checkpoint=ck,
                        checkpoint_every=args.checkpoint_every, resume=args.resume, **params)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        results.append(res)
    reason = stop_requested()
    if reason is not None and not results:
        raise Interrupted(reason, "the grain's preparation")
    interrupted = reason is not None and (len(results) < args.grains or any(r.interrupted for r in results))
    if args.out:
        out = Path(args.out)
        save_results(results, out, params={**params, **extra, "interrupted": interrupted,
                                           "seeds": [args.seed + k for k in range(args.grains)]})
        plot_force_displacement(results, out.with_suffix(".png"))
    if args.vtk:
        for k, res in enumerate(results):
            if res.frames:
                write_vtk(res, Path(args.vtk) / f"grain_{args.seed + k}")
    if interrupted:
        where = f"results in {args.out}" if args.out else "nothing written (no --out)"
        more = f"; --resume continues from {prefix}.grain_*.h5" if prefix else ""
        _say_interrupted(args, reason, f"{len(results)} of {args.grains} grains, the last one at step "
                                       f"{results[-1].steps if results else 0}; {where}{more}")
    elif default_ck:
        _remove_checkpoints(cks)
    if args.json:
        rows = [_nan_to_none(r.scalars()) for r in results]
        print(json.dumps(rows[0] if len(rows) == 1 else rows))
    else:
        for k, res in enumerate(results):
            fr = (f"F_R {res.F_R:.4g} N ({res.failure_mode}), sigma_R {res.sigma_R / 1e6:.4g} MPa" if res.failed
                  else "did not fail within the travel")
            print(f"grain {args.seed + k}: d {res.d * 100:.2f} cm, {res.n_tetra} tetrahedra, {res.n_bonds} bonds: "
                  f"{fr}; {res.bonds_broken} bonds broken, dS {res.dS * 1e4:.3g} cm^2, "
                  f"E_rupt {res.E_rupt_ledger:.3g} J, W_ext {res.W_ext:.3g} J, {res.steps} steps, {res.wall_s:.1f} s")
        if args.out:
            print(f"results: {args.out} (figure {Path(args.out).with_suffix('.png')})")
    return 130 if interrupted else 0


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
    _check_bond_modulus(args)
    kw = {"strain": args.strain, "velocity": args.velocity, "dt": args.dt, "tol": args.tol, "solver": args.method,
          "mu_wall": args.mu_wall, "record_every": args.record_every}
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
    _check_checkpoint_every(args)
    gam = _gamma_arg(args.gamma) if args.gamma is not None else None
    if gam is not None and (args.breakable or args.unbreakable):
        raise CliError("--gamma needs both forms (leave out --breakable / --unbreakable)")
    out = Path(args.out) if args.out else None
    if out is not None:
        _check_out_file(args.out)
    prefix, default_ck = _checkpoint_prefix(args, out, fallback="out/oedometer/checkpoint")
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
            ck = _checkpoint_file(prefix, name, cks)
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
        rows[name] = _nan_to_none(sc)
    if interrupted:
        steps = ", ".join(f"{n} at step {r.summary['steps']}" for n, r in results.items())
        where = f"partial results in {out}" if out is not None else "nothing written (no --out)"
        more = f"; --resume continues from {prefix}.*.h5" if prefix else ""
        _say_interrupted(args, reason, f"{steps}; {where}{more}")
    elif default_ck:
        _remove_checkpoints(cks)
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
                  f"{sc['steps']} steps, {sc['wall_s']:.1f} s")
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
    return 0 if all(r.summary["reached_strain"] for r in results.values()) else 2


def _gamma_cmd(args) -> int:
    from lcpgrain.scenes.oedometer import OedometerError, gamma

    kw = _oed_kwargs(args)
    try:
        smp, _ = _sample_for(args)
        res = gamma(smp, runs=args.runs, seed=args.seed, progress=not args.json, paired=not args.no_control,
                    paired_noise=args.control_noise and not args.no_control, **kw)
    except OedometerError as exc:
        raise CliError(str(exc)) from None
    res = _nan_to_none(res)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps(res, indent=1, default=float))
        tmp.replace(out)
    if res["interrupted"]:
        where = f"partial results in {args.out}" if args.out else "nothing written (no --out)"
        _say_interrupted(args, stop_requested() or "request",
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


def _methods_cmd(args) -> int:
    import lcpgrain

    print("\n".join(lcpgrain.methods()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lcpgrain", description="NSCD contact problems of breakable grains, checked.",
                epilog="exit codes: 0 done (converged), 2 not converged, 1 bad input or usage error "
                       "(one line on stderr), 130 interrupted")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("solve", help="solve an FCLIB problem file")
    s.add_argument("problem", help="FCLIB HDF5 file (local or global)")
    s.add_argument("--method", default="auto", help="solver (see `lcpgrain methods`); default auto")
    s.add_argument("--tol", type=float, default=1e-8, help="target Siconos error (default 1e-8)")
    s.add_argument("--max-iter", type=int, default=None, help="iteration cap (method's default)")
    s.add_argument("--time-limit", type=float, default=None, help="wall-time limit, s")
    s.add_argument("--out", default=None, help="write the problem and /solution to this FCLIB file")
    s.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    s.set_defaults(fn=_solve_cmd)
    d = sub.add_parser("demo", help="build a granular contact problem, solve and cross-check it")
    d.add_argument("--bodies", type=int, default=2000, help="rigid bodies in the built-in scene")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo", help="output folder (FCLIB file, figure, summary)")
    d.add_argument("--solver-only", action="store_true", help="skip the study part (crushing, oedometer, Gamma)")
    d.set_defaults(fn=_demo_cmd)
    e = sub.add_parser("example", help="run a small scene with an analytic expectation (rest, incline, drop, "
                                       "tower, plate)")
    e.add_argument("name", help="rest, incline, drop, tower or plate; then --name VALUE pairs "
                                "(e.g. --angle 30 --mu 0.4)")
    e.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    e.set_defaults(fn=_example_cmd)
    c = sub.add_parser("crush", help="crush breakable grains between two plates (F_R, sigma_R, energy split)")
    c.add_argument("--size", type=float, default=None,
                   help=f"largest grain dimension d, m (default {_CRUSH_SIZE}; with --mesh the hull is rescaled to it "
                        "unless --mesh-scale is given)")
    c.add_argument("--mesh", default=None, metavar="FILE",
                   help="crush the convex hull of this mesh (STL, OBJ, PLY, ...; needs the extra 'mesh') instead of "
                        "a random grain; a warning gives the volume the hull adds to a non-convex mesh")
    c.add_argument("--mesh-scale", type=float, default=None, metavar="F",
                   help="with --mesh: factor from the file's units to metres (e.g. 0.001 for mm), keeping the "
                        "scanned size (not with --size)")
    c.add_argument("--cohesion", type=float, default=1e6, help="normal cohesion C_n, Pa (default 1e6)")
    c.add_argument("--friction", type=float, default=0.4, help="friction mu (default 0.4)")
    c.add_argument("--grains", type=int, default=1, help="number of grains (seeds seed, seed+1, ...)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--tetra-size", type=float, default=0.02,
                   help="target sub-grain (tetrahedron) size, m (default 0.02: about 30-50 tetrahedra at 4 cm)")
    c.add_argument("--split", default="surface", choices=("surface", "delaunay", "star"),
                   help="split of the grain into tetrahedra (default surface: points on the hull's edges and "
                        "faces too; star: the study's 12 tetrahedra)")
    c.add_argument("--bond-modulus", type=float, default=1e10,
                   help="bond modulus E_b, Pa (default 1e10: elastic bonds; inf: the study's rigid bonds)")
    c.add_argument("--velocity", type=float, default=0.05, help="drive speed of the upper plate, m/s")
    c.add_argument("--dt", type=float, default=1e-4, help="time step, s (default 1e-4)")
    c.add_argument("--tol", type=float, default=1e-4, help="solver tolerance (default 1e-4)")
    c.add_argument("--method", default="auto", help="solver method (default auto)")
    c.add_argument("--max-travel", type=float, default=0.1, help="stop after this drive travel / d")
    c.add_argument("--out", default=None, help="HDF5 results file (schema lcpgrain.crush/2; figure beside it)")
    c.add_argument("--vtk", default=None, help="folder for VTK frames of the fragments (ParaView .pvd)")
    c.add_argument("--frame-every", type=int, default=10, help="steps between VTK frames (default 10)")
    c.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    _add_checkpoint_options(c, "checkpoint file prefix (default: beside --out, F.h5 -> F.checkpoint.grain_<seed>.h5)")
    c.set_defaults(fn=_crush_cmd, interruptible=True)
    m = sub.add_parser("methods", help="list the solver methods")
    m.set_defaults(fn=_methods_cmd)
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
            _add_checkpoint_options(o, "checkpoint file prefix (default: beside --out, F.h5 -> "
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
    from lcpgrain.ensemble import add_sweep_parser  # `lcpgrain sweep` (issue 8)

    add_sweep_parser(sub).set_defaults(interruptible=True)
    return p


def _add_checkpoint_options(parser, prefix_help: str) -> None:
    parser.add_argument("--checkpoint", default=None, metavar="PREFIX", help=prefix_help)
    parser.add_argument("--checkpoint-every", type=int, default=1000, metavar="N",
                        help="steps between checkpoints (default 1000; one more when a run ends or is stopped)")
    parser.add_argument("--no-checkpoint", action="store_true", help="no checkpoint beside --out")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint when there is one")


def _is_input_error(exc: BaseException) -> bool:
    """lcpgrain's typed bad-input errors (ModelError, GeometryError, BondError, SimulationError,
    CheckpointError, ExampleError, ...): ValueError subclasses defined in lcpgrain."""
    return any(isinstance(exc, ValueError) and c.__module__.startswith("lcpgrain.") for c in type(exc).__mro__)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lcpgrain``; returns the exit code."""
    from lcpgrain.problem import ProblemError
    from lcpgrain.solvers import SolverOptionError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.cmd != "example":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.params = extra
    try:
        if getattr(args, "interruptible", False):
            with graceful_stop():
                return args.fn(args)
        return args.fn(args)
    except Interrupted as exc:  # stopped while nothing could be kept (e.g. the sample's settling)
        print(f"lcpgrain {args.cmd}: {exc}: nothing written", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"interrupted": True, "reason": exc.reason, "stage": exc.stage}))
        return 130
    except (ProblemError, SolverOptionError, CliError, FileNotFoundError, IsADirectoryError,
            PermissionError, OSError) as exc:
        print(f"lcpgrain {args.cmd}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except ValueError as exc:
        if not _is_input_error(exc):
            raise
        print(f"lcpgrain {args.cmd}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"lcpgrain {args.cmd}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
