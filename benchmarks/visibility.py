"""Benchmark of the visibility modes (issue 3); prints one JSON object per scene and mode.

    .venv/bin/python benchmarks/visibility.py [--scenes thesis,furniture] [--shots N] [--resolution R] [--calibrate]

Per scene and mode (``rays``, ``hemicube+rays``, ``auto``): the bake after JIT
warm-up of the first ``--shots`` shots (default: 4 for the thesis room, its
lights, 32 subsources, about the 33 of thesis Fig. 4.4; 2 for the furniture room;
``--shots 0`` bakes to convergence): total and shooting time (meshing and BSP
excluded, ``time_shoot_s``), of which the lights' exact penumbrae (the same
work in every mode) and the rest (``visibility_mode_seconds``), time per subsource, subsources, rays cast, rays
per second, the share of (subsource, vertex) pairs the pre-test decided, and
the largest difference to the ``rays`` result.  Per scene (mode
``reference``): the ray set of the first shot (every subsource centroid to
every receiving vertex in front of it) traced by the solver's BSP kernel
(packed layout, all threads and one thread; on the surface-area-heuristic tree
and, one thread, on the tree of the thesis' balance rule with and without the
subtree boxes), by the unpacked kernel, and,
when the ``embreex`` package is installed (``pip install -e '.[bench]'``), by
Embree, with rays per second, CPU seconds per wall second (threads used) and
agreement; and the polygon tests per ray with and without the direction
pruning of thesis §4.2 / Fig. 4.3.  The machine is shared and noisy: compare
numbers of one run (every time is the best of ``--repeat``).

``--calibrate`` also times the pieces of the ``auto`` cost model
(:class:`radiosity_usd.solve.hybrid.VisibilityCost`) on the first shot: one ray,
one pre-test look-up, one hemicube at two resolutions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radiosity_usd.accel import _unbounded  # noqa: E402
from radiosity_usd.scenes import rooms  # noqa: E402
from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.kernels.bsp import (  # noqa: E402
    bsp_occluded_segments,
    bsp_occluded_segments_packed,
    bsp_occlusion_stats_batch,
)
from radiosity_usd.kernels.hemicube import PRETEST_CANDIDATES, hemicube_frame, render_item_buffers  # noqa: E402
from radiosity_usd.kernels.shoot import node_unshot, select_subsources, shoot, shoot_hemicubes  # noqa: E402
from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh  # noqa: E402
from radiosity_usd.accel import build_occluders, occluder_faces  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve  # noqa: E402
from radiosity_usd.solve.hybrid import HEMICUBE_INVISIBLE_RADIUS, vertex_faces  # noqa: E402

SCENES = {
    "thesis": (ROOT / "samples" / "thesis_room.usda", rooms.THESIS_ROOM_MAX_EDGE),
    "furniture": (ROOT / "samples" / "furniture_room.usda", rooms.FURNITURE_ROOM_MAX_EDGE),
}

#: shots baked per scene unless --shots is given (None: to convergence).  The
#: thesis room's first four shots are its four lights, 8 subsources each: about
#: the 33 subsources of thesis Fig. 4.4 (five lights, 107 s in 1996)
DEFAULT_SHOTS = {"thesis": 4, "furniture": 2}


def best_of(n, f):
    """(best wall seconds, CPU seconds of that call, result) of ``n`` calls of ``f``."""
    best = (np.inf, 0.0, None)
    for _ in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        r = f()
        w, c = time.perf_counter() - w0, time.process_time() - c0
        if w < best[0]:
            best = (w, c, r)
    return best


def first_shot(scene, settings):
    """The first shot's subsources and what its kernels need."""
    st = settings.resolved(scene)
    mesh = build_receiver_mesh(scene, st.max_edge, crease_angle_deg=st.crease_angle,
                               max_subsource_power=st.max_subsource_power)
    unshot = mesh.element_emission.copy()
    power = mesh.element_area * (unshot @ LUMINANCE)
    patch_power = np.add.reduceat(power, mesh.patch_leaf_start.astype(np.int64))
    p = int(np.argmax(patch_power))
    node_u = np.zeros((mesh.node_area.shape[0], 3))
    node_unshot(int(mesh.patch_node_start[p]), int(mesh.patch_node_stop[p]), mesh.node_leaf_start,
                mesh.node_leaf_stop, mesh.element_area, unshot, mesh.node_area, node_u)
    subs = np.empty(mesh.node_area.shape[0], np.int32)
    k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, node_u, mesh.node_child_start,
                          mesh.node_child_count, mesh.node_children, LUMINANCE.copy(),
                          st.max_subsource_power * float(power.sum()), st.max_subsource_edge, subs)
    return st, mesh, node_u, subs, int(k)


def first_shot_rays(mesh, st, subs, k, max_rays):
    """Segments (origins, targets): the subsources to every receiving vertex in front of them."""
    o, q = [], []
    recv = mesh.vertex_sample[mesh.vertex_receiver]
    for n in subs[:k]:
        c = mesh.node_centroid[n]
        front = (recv - c) @ mesh.node_normal[n] > st.ray_epsilon
        q.append(recv[front])
        o.append(np.broadcast_to(c, (int(front.sum()), 3)))
    o = np.ascontiguousarray(np.concatenate(o))
    q = np.ascontiguousarray(np.concatenate(q))
    if o.shape[0] > max_rays:
        sel = np.sort(np.random.default_rng(0).choice(o.shape[0], max_rays, replace=False))
        o, q = np.ascontiguousarray(o[sel]), np.ascontiguousarray(q[sel])
    return o, q


def reference(name, scene, settings, max_rays, repeat):
    st, mesh, _, subs, k = first_shot(scene, settings)
    o, q = first_shot_rays(mesh, st, subs, k, max_rays)
    n_rays = o.shape[0]
    bsp = build_occluders(scene)
    packed = bsp.packed()
    eps = st.ray_epsilon
    bsp_occluded_segments_packed(o[:10], q[:10], eps, *packed)
    bsp_occluded_segments(o[:10], q[:10], eps, *bsp.arrays())
    t_bsp, c_bsp, occ = best_of(repeat, lambda: bsp_occluded_segments_packed(o, q, eps, *packed))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        t_bsp1, _, _ = best_of(repeat, lambda: bsp_occluded_segments_packed(o, q, eps, *packed))
    finally:
        numba.set_num_threads(threads)
    t_old, _, occ_old = best_of(1, lambda: bsp_occluded_segments(o, q, eps, *bsp.arrays()))
    # the tree and walk of before: the thesis' split rule, and with / without the subtree boxes
    balance = build_occluders(scene, split_cost="balance")
    p_bal = balance.packed()
    p_bal_nobox = (np.ascontiguousarray(np.concatenate([balance.node_plane, _unbounded(balance.n_nodes)], axis=1)),
                   *p_bal[1:])
    variants = {}
    numba.set_num_threads(1)
    try:
        for key, arrs in (("balance", p_bal), ("balance_without_boxes", p_bal_nobox)):
            t_v, _, occ_v = best_of(repeat, lambda: bsp_occluded_segments_packed(o, q, eps, *arrs))
            variants[key] = dict(rays_per_s_1thread=n_rays / t_v, sah_speedup=t_v / t_bsp1,
                                 n_nodes=balance.n_nodes, n_references=balance.n_references,
                                 same_answers=bool(np.array_equal(occ_v, occ)))
    finally:
        numba.set_num_threads(threads)
    n_stat = min(o.shape[0], 200_000)
    occ_p, tests, occ_u, tests_u = bsp_occlusion_stats_batch(o[:n_stat], q[:n_stat], eps, *bsp.arrays())
    n = o.shape[0]
    out = dict(scene=name, mode="reference", split_variants=variants, vertices=mesh.n_vertices, occluder_triangles=int(bsp.v0.shape[0]),
               bsp=dict((key, bsp.stats()[key]) for key in ("n_nodes", "n_references", "depth", "build_seconds")),
               first_shot_subsources=k, rays=int(n), occluded_fraction=float(occ.mean()),
               threads=threads, bsp_seconds=t_bsp, bsp_rays_per_s=n / t_bsp, bsp_cpu_per_wall=c_bsp / t_bsp,
               bsp_1thread_rays_per_s=n / t_bsp1, bsp_unpacked_rays_per_s=n / t_old,
               packed_equals_unpacked=bool(np.array_equal(occ, occ_old)),
               polygon_tests_per_ray_pruned=float(tests.mean()),
               polygon_tests_per_ray_unpruned=float(tests_u.mean()),
               polygon_tests_saved=float(1.0 - tests.sum() / max(tests_u.sum(), 1)),
               pruned_equals_unpruned=bool(np.array_equal(occ_p, occ_u)))
    try:
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        out["embree"] = "skipped: embreex is not installed (pip install -e '.[bench]')"
        return out
    tri = np.stack([bsp.v0, bsp.v0 + bsp.e1, bsp.v0 + bsp.e2], axis=1).astype(np.float32)
    es = rtcs.EmbreeScene()
    TriangleMesh(es, tri)
    # Embree works in float32: the segment ends are pulled in by 1e-5 of the
    # segment (float32 rounds 1 - 1e-8 to 1, and every segment ends on a surface)
    d = q - o
    m = 1e-5
    eo = np.ascontiguousarray((o + m * d).astype(np.float32))
    ed = np.ascontiguousarray(d.astype(np.float32))
    far = np.full(n, 1.0 - 2.0 * m, np.float32)
    es.run(eo[:10], ed[:10], query="OCCLUDED", dists=far[:10])
    t_e, c_e, hit = best_of(repeat, lambda: es.run(eo, ed, query="OCCLUDED", dists=far))
    hit = hit >= 0
    out.update(embree_seconds=t_e, embree_rays_per_s=n / t_e, embree_cpu_per_wall=c_e / t_e,
               bsp_over_embree_throughput=t_e / t_bsp, bsp_1thread_over_embree=t_e / t_bsp1,
               # per CPU second: the fair ratio on a shared machine (embreex traces on one thread)
               bsp_over_embree_per_cpu_second=c_e / c_bsp if c_bsp > 0 else 0.0,
               embree_agreement=float(np.mean(hit == occ)))
    return out


def calibrate(name, scene, settings, repeat):
    """Seconds of the cost model's pieces on the first shot (see VisibilityCost)."""
    st, mesh, node_u, subs, k = first_shot(scene, settings)
    bsp = build_occluders(scene)
    packed = bsp.packed()
    of = occluder_faces(scene)
    empty = (np.zeros((0, 4)), np.zeros((0, 4), np.int32), np.zeros(0, np.int32), packed[3])
    V = mesh.n_vertices
    d_rad = np.zeros((V, 3))
    rays = np.zeros(V, np.int64)
    mixed = np.zeros(V, np.bool_)
    decided = np.zeros((V, 2), np.int64)
    vpos = mesh.vertex_sample
    # the thesis' near field alone, every leaf uniform at its mean (a first shot: a light's)
    near2 = np.full(mesh.node_area.shape[0], settings.near_distance**2)
    lin2 = np.zeros(mesh.node_area.shape[0])
    corners = np.zeros((mesh.n_elements, 3, 3))

    def rays_shot(arrs):
        shoot(vpos, mesh.vertex_normal, mesh.vertex_reflectance, mesh.vertex_receiver, mesh.node_points,
              mesh.node_normal, mesh.node_centroid, mesh.node_area, mesh.node_child_start, mesh.node_child_count,
              mesh.node_children, node_u, mesh.node_leaf_start, corners, subs, k, near2, lin2, st.ray_epsilon, *arrs,
              d_rad, rays, mixed)
        return int(rays.sum())

    t_rays, _, n_rays = best_of(repeat, lambda: rays_shot(packed))
    t_base, _, _ = best_of(repeat, lambda: rays_shot(empty))
    (vs, ve, vf), _ = vertex_faces(mesh)
    out = dict(scene=name, mode="calibrate", subsources=k, occluder_triangles=int(bsp.v0.shape[0]),
               rays=n_rays, ray_s=(t_rays - t_base) / max(n_rays, 1), shot_without_rays_s=t_base)
    for R in (settings.hemicube_resolution // 2, settings.hemicube_resolution):
        C = PRETEST_CANDIDATES
        shape = (k, 5, R, R)
        ids, tri = np.empty(shape, np.int32), np.empty(shape, np.int32)
        depth = np.empty(shape)
        cz, cf = np.empty(shape + (C,)), np.empty(shape + (C,), np.int32)
        cen = np.ascontiguousarray(mesh.node_centroid[subs[:k]])
        nrm = np.ascontiguousarray(mesh.node_normal[subs[:k]])
        frames = np.ascontiguousarray(np.stack([hemicube_frame(*x) for x in nrm]))

        def render():
            render_item_buffers(cen, nrm, R, 0.5 * st.ray_epsilon, bsp.v0, bsp.e1, bsp.e2, of, ids, tri, depth, cz, cf)

        t_render, _, _ = best_of(repeat, render)
        acc = np.zeros((V, 3))
        counts = np.zeros((V, 3), np.int64)

        def hybrid(arrs):
            acc[:] = 0.0
            rays[:] = 0
            counts[:] = 0
            shoot_hemicubes(vpos, mesh.vertex_normal, mesh.vertex_receiver, mesh.node_points, mesh.node_normal,
                            mesh.node_centroid, mesh.node_area, mesh.node_child_start, mesh.node_child_count,
                            mesh.node_children, node_u, mesh.node_leaf_start, corners, subs, 0, k, near2, lin2,
                            st.ray_epsilon, *arrs,
                            ids, tri, cz, cf, frames, R, vs, ve, vf, -1, HEMICUBE_INVISIBLE_RADIUS, acc, rays, counts,
                            decided)
            return counts.sum(axis=0)

        t_hyb_base, _, c = best_of(repeat, lambda: hybrid(empty))
        t_hyb, _, c = best_of(repeat, lambda: hybrid(packed))
        looked = int(c.sum())
        out[f"R{R}"] = dict(hemicube_s=t_render / k, lookups=looked, ambiguous=float(c[0] / max(looked, 1)),
                            lookup_s=(t_hyb_base - t_base) / max(looked, 1), hybrid_shot_s=t_render + t_hyb,
                            rays_shot_s=t_rays)
    return out


def bake(name, scene, settings, repeat):
    solve(scene, Settings(**{**settings.__dict__, "max_shots": 1}))  # JIT warm-up
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = solve(scene, settings)
        total = time.perf_counter() - t0
        if best is None or total < best[0]:
            best = (total, sol)
    total, sol = best
    s = sol.stats
    out = dict(scene=name, mode=settings.visibility, hemicube_resolution=settings.hemicube_resolution,
               vertices=s["vertices"], shots=s["shots"], subsources=s["subsources"],
               bake_seconds=total, shoot_seconds=s["time_shoot_s"],
               # the exact penumbrae of the lights' shots: the same work in every mode
               penumbra_seconds=s["time_penumbra_s"], penumbra_vertex_shots=s["penumbra_vertex_shots"],
               visibility_mode_seconds=s["time_shoot_s"] - s["time_penumbra_s"],
               seconds_per_subsource=s["time_shoot_s"] / max(s["subsources"], 1),
               rays=s["rays"], rays_per_s=s["rays"] / s["time_shoot_s"] if s["time_shoot_s"] else 0.0)
    if settings.visibility != "rays":
        tested = s["pretest_visible"] + s["pretest_invisible"] + s["pretest_ambiguous"]
        out.update(hemicube_shots=s["hemicube_shots"],
                   pretest_resolved_percent=100.0 * (s["pretest_visible"] + s["pretest_invisible"]) / max(tested, 1))
    return out, sol.radiosity


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="thesis,furniture")
    ap.add_argument("--shots", type=int, default=None,
                    help="shots per bake (default: thesis room 4, furniture room 2; 0: to convergence)")
    ap.add_argument("--resolution", type=int, default=Settings.hemicube_resolution,
                    help=f"hemicube resolution (default {Settings.hemicube_resolution})")
    ap.add_argument("--max-rays", type=int, default=2_000_000, help="reference ray set size cap")
    ap.add_argument("--repeat", type=int, default=2, help="timings are the best of this many runs")
    ap.add_argument("--calibrate", action="store_true")
    args = ap.parse_args()
    for name in args.scenes.split(","):
        path, max_edge = SCENES[name]
        scene = read_stage(path)
        shots = args.shots if args.shots is not None else DEFAULT_SHOTS[name]
        shots = None if shots == 0 else shots
        base = Settings(max_edge=max_edge, hemicube_resolution=args.resolution,
                        **({} if shots is None else {"max_shots": shots}))
        print(json.dumps(reference(name, scene, base, args.max_rays, args.repeat)), flush=True)
        if args.calibrate:
            print(json.dumps(calibrate(name, scene, base, args.repeat)), flush=True)
        ref = None
        for mode in ("rays", "hemicube+rays", "auto"):
            out, rad = bake(name, scene, Settings(**{**base.__dict__, "visibility": mode}), args.repeat)
            if ref is None:
                ref = rad
            out["max_relative_difference_to_rays"] = float(np.max(np.abs(rad - ref)) / max(np.max(np.abs(ref)), 1e-300))
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
