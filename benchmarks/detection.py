"""Contact detection on an oedometer-sized sample: 850 star grains, 10,200 tetrahedra.

Packing (simple, no dynamics): seeds on a jittered 10 x 10 x 9 lattice of 3 cm in a
30 x 30 cm box (850 of the 900 kept, the top layer half full); each grain is the
convex hull of 8 vertices of its Voronoi cell (chosen by farthest-point sampling),
shrunk about the seed by ``SHRINK`` so that neighbours nearly touch, then split into
12 tetrahedra (star split on its centroid). Grains do not overlap (each lies in its
own cell); the 12 tetrahedra of a grain touch by their 18 shared faces (and along
edges, and all at the centroid).

Timed, best of 5 after the JIT warm-up: broad phase (world geometry + grid,
``broad_phase``), narrow phase (SAT + clipping on those pairs, ``narrow_phase``) and
``detect`` as a whole, serial and on all numba threads; at 1 mm alert (grains are 2-6
mm apart: only in-grain contacts) and 5 mm (neighbour grains within alert). Issue
target: <= 30 ms per step broad + narrow (a prototype here: 34 ms broad + 16 ms narrow).

Run: ``python benchmarks/detection.py [--repeat 5] [--threads N]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, cKDTree

from lcpgrain.dynamics.detection import (KIND_EDGE, KIND_FACE, KIND_VERTEX, DetectionOptions, broad_phase, detect,
                                         narrow_phase)
from lcpgrain.dynamics.shapes import ShapeTable
from lcpgrain.geometry import grain_from_points

BOX = 0.30  # m, box side
CELL = 0.03  # m, lattice spacing
SHRINK = 0.87  # cell shrink factor about its seed
N_GRAINS = 850
ALERT = 1e-3  # m, about 7 % of a grain radius (the run repeats at 5 mm: neighbour grains within alert)


def _farthest_points(v: np.ndarray, k: int, centre: np.ndarray) -> np.ndarray:
    first = int(np.argmax(np.linalg.norm(v - centre, axis=1)))
    chosen = [first]
    d = np.linalg.norm(v - v[first], axis=1)
    while len(chosen) < k:
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return v[chosen]


def packing(seed: int = 0):
    """Grains (list of Grain), box height (m), solid fraction."""
    rng = np.random.default_rng(seed)
    n = int(round(BOX / CELL))
    nz = int(np.ceil(N_GRAINS / n**2))
    idx = np.array([(i, j, k) for k in range(nz) for i in range(n) for j in range(n)], dtype=float)[:N_GRAINS]
    seeds = (idx + 0.5) * CELL + rng.uniform(-0.2, 0.2, idx.shape) * CELL
    height = nz * CELL
    tree = cKDTree(seeds)
    grains = []
    for gi, c in enumerate(seeds):
        nb = [j for j in tree.query_ball_point(c, 2.5 * CELL) if j != gi]
        hs = []
        for j in nb:
            nrm = seeds[j] - c
            dist = np.linalg.norm(nrm)
            nrm /= dist
            hs.append(np.r_[nrm, -(nrm @ c + 0.5 * dist)])  # n . x - (n.c + d/2) <= 0
        for ax, top in ((0, BOX), (1, BOX), (2, height)):
            e = np.zeros(3)
            e[ax] = 1.0
            hs.append(np.r_[e, -top])
            hs.append(np.r_[-e, 0.0])
        cell = HalfspaceIntersection(np.array(hs), c).intersections
        cell = np.unique(np.round(cell, 12), axis=0)
        cell = cell[ConvexHull(cell).vertices]
        cell = c + SHRINK * (cell - c)
        pts = _farthest_points(cell, 8, c)
        grains.append(grain_from_points(pts, split="star"))
    solid = sum(g.volume for g in grains)
    top = max(g.points[:, 2].max() for g in grains)
    return grains, top, solid / (BOX * BOX * top)


def _best(fn, repeat):
    """Best wall (perf_counter) and CPU (thread_time) seconds of repeat calls, and the last result."""
    wall = cpu = np.inf
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.thread_time()
        out = fn()
        cpu = min(cpu, time.thread_time() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return wall, cpu, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    args = ap.parse_args(argv)
    import numba
    if args.threads:
        numba.set_num_threads(args.threads)
    t0 = time.perf_counter()
    grains, top, phi = packing()
    tets = np.concatenate([g.tet_points for g in grains])
    shapes = ShapeTable.from_tetrahedra(tets)
    t_pack = time.perf_counter() - t0
    n = shapes.n_bodies
    deq = np.mean([g.equivalent_diameter for g in grains])
    dmax = np.mean([g.d for g in grains])
    print(f"packing: {len(grains)} grains, {n} tetrahedra, box {BOX * 100:.0f} x {BOX * 100:.0f} x "
          f"{top * 100:.1f} cm, solid fraction {phi:.3f} (e = {1 / phi - 1:.2f}), equivalent diameter "
          f"{deq * 100:.2f} cm, largest dimension {dmax * 100:.2f} cm, built in {t_pack:.1f} s")
    try:
        import os
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        load = float("nan")
    print(f"numba threads {numba.get_num_threads()}, load average {load:.2f} on {os.cpu_count()} cpus "
          f"(wall times below include whatever else runs; cpu = this thread's time)")
    pos, rot = shapes.centroid, shapes.rotation
    n_bond_pts = sum(3 * len(g.bonds) for g in grains)
    for alert in (ALERT, 5 * ALERT):
        for parallel in (False, True):
            opts = DetectionOptions(parallel=parallel)
            t0 = time.perf_counter()
            detect(shapes, pos, rot, alert, options=opts)  # JIT compile or cache load
            t_first = time.perf_counter() - t0
            wb, cb, pairs = _best(lambda: broad_phase(shapes, pos, rot, alert, opts), args.repeat)
            wn, cn, c = _best(lambda: narrow_phase(shapes, pos, rot, alert, pairs, opts), args.repeat)
            wt, ct, _ = _best(lambda: detect(shapes, pos, rot, alert, options=opts), args.repeat)
            npairs = len(pairs)
            same = c.body_a // 12 == c.body_b // 12
            big = (c.kind == KIND_FACE) & (c.area > 1e-9)
            npair_c = np.unique(c.body_a * n + c.body_b).size
            label = f"alert {alert * 1e3:.0f} mm, {'parallel' if parallel else 'serial'}"
            print(f"[{label}] first call {t_first:.2f} s | candidate pairs {npairs} | pairs in contact {npair_c} | "
                  f"contacts {len(c)} (face {np.sum(c.kind == KIND_FACE)}, vertex "
                  f"{np.sum(c.kind == KIND_VERTEX)}, edge {np.sum(c.kind == KIND_EDGE)}; between grains "
                  f"{np.sum(~same)}; in-grain face points with area {np.sum(big & same)} = 3 x bonds "
                  f"{n_bond_pts}: {np.sum(big & same) == n_bond_pts})")
            cpu = "" if parallel else f" | cpu {cb * 1e3:.2f} + {cn * 1e3:.2f} = {(cb + cn) * 1e3:.2f} ms"
            print(f"[{label}] broad {wb * 1e3:.2f} ms + narrow {wn * 1e3:.2f} ms = {(wb + wn) * 1e3:.2f} ms "
                  f"per step (detect {wt * 1e3:.2f} ms){cpu} | narrow {wn / max(npairs, 1) * 1e6:.3f} us "
                  f"per candidate pair")
    print("target (issue): <= 30 ms per step broad + narrow at 1 mm alert; prototype here 34 + 16 ms")


if __name__ == "__main__":
    main()
