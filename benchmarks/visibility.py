"""Benchmark of the visibility modes (issue 3); prints one JSON object per scene and mode.

    .venv/bin/python benchmarks/visibility.py [--scenes thesis,furniture] [--shots N] [--resolution R]

Per scene and mode (``rays``, ``hemicube+rays``, ``auto``): the bake time of
the first ``--shots`` shots after JIT warm-up (meshing and BSP excluded,
``time_shoot_s``), time per subsource, subsources, rays cast, rays per second
(rays mode), and the share of (subsource, vertex) pairs the pre-test decided.
Per scene (mode ``reference``): the ray set of the first shot (every
subsource centroid to every receiving vertex in front of it) traced by the BSP
kernel and, when the ``embreex`` package is installed (``pip install -e
'.[bench]'``), by Embree, with rays per second of both and their agreement;
and the polygon tests per ray with and without the direction pruning of
thesis §4.2 / Fig. 4.3.  The machine is shared and noisy: compare numbers of
one run.  ``--calibrate`` also times the pieces of the ``auto`` cost model
(:class:`radiosity_usd.solver.VisibilityCost`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radiosity_usd.io import rooms  # noqa: E402
from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.kernels.bsp import bsp_occluded_segments, bsp_occlusion_stats_batch  # noqa: E402
from radiosity_usd.accel import hemicube_item_buffer  # noqa: E402
from radiosity_usd.kernels.shoot import node_unshot, select_subsources  # noqa: E402
from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh  # noqa: E402
from radiosity_usd.solver import Settings, build_occluders, occluder_faces, solve  # noqa: E402

SCENES = {
    "thesis": (ROOT / "samples" / "thesis_room.usda", rooms.THESIS_ROOM_MAX_EDGE),
    "furniture": (ROOT / "samples" / "furniture_room.usda", rooms.FURNITURE_ROOM_MAX_EDGE),
}


def first_shot_rays(scene, settings, max_rays):
    """Segments (origins, targets) of the first shot's subsources to every
    receiving vertex in front of them, and the mesh."""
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
        sel = np.random.default_rng(0).choice(o.shape[0], max_rays, replace=False)
        o, q = np.ascontiguousarray(o[sel]), np.ascontiguousarray(q[sel])
    return o, q, st, mesh, int(k)


def reference(name, scene, settings, max_rays, calibrate):
    o, q, st, mesh, k = first_shot_rays(scene, settings, max_rays)
    bsp = build_occluders(scene)
    arrays = bsp.arrays()
    bsp_occluded_segments(o[:10], q[:10], st.ray_epsilon, *arrays)
    t0 = time.perf_counter()
    occ = bsp_occluded_segments(o, q, st.ray_epsilon, *arrays)
    t_bsp = time.perf_counter() - t0
    occ_p, tests, occ_u, tests_u = bsp_occlusion_stats_batch(o, q, st.ray_epsilon, *arrays)
    out = dict(scene=name, mode="reference", vertices=mesh.n_vertices, occluder_triangles=int(bsp.v0.shape[0]),
               first_shot_subsources=k, rays=int(o.shape[0]), occluded_fraction=float(occ.mean()),
               bsp_seconds=t_bsp, bsp_rays_per_s=o.shape[0] / t_bsp,
               polygon_tests_per_ray_pruned=float(tests.mean()),
               polygon_tests_per_ray_unpruned=float(tests_u.mean()),
               polygon_tests_saved=float(1.0 - tests.sum() / max(tests_u.sum(), 1)),
               pruned_equals_unpruned=bool(np.array_equal(occ_p, occ_u)))
    try:
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        out["embree"] = "skipped: embreex is not installed (pip install -e '.[bench]')"
    else:
        tri = np.stack([bsp.v0, bsp.v0 + bsp.e1, bsp.v0 + bsp.e2], axis=1).astype(np.float32)
        es = rtcs.EmbreeScene()
        TriangleMesh(es, tri)
        d = q - o
        m = st.ray_epsilon / np.linalg.norm(d, axis=1)
        eo = (o + m[:, None] * d).astype(np.float32)
        ed = d.astype(np.float32)
        far = (1.0 - 2.0 * m).astype(np.float32)
        es.run(eo[:10], ed[:10], query="OCCLUDED", dists=far[:10])
        t0 = time.perf_counter()
        hit = es.run(eo, ed, query="OCCLUDED", dists=far) >= 0
        t_e = time.perf_counter() - t0
        out.update(embree_seconds=t_e, embree_rays_per_s=o.shape[0] / t_e,
                   bsp_over_embree_throughput=t_e / t_bsp, embree_agreement=float(np.mean(hit == occ)))
    if calibrate:
        R = settings.hemicube_resolution
        of = occluder_faces(scene)
        hemicube_item_buffer(o[0], mesh.node_normal[0], R, st.ray_epsilon, bsp, of)
        t0 = time.perf_counter()
        for _ in range(20):
            hemicube_item_buffer(o[0], mesh.node_normal[0], R, st.ray_epsilon, bsp, of)
        out.update(calibrate_hemicube_s=(time.perf_counter() - t0) / 20, calibrate_ray_s=t_bsp / o.shape[0],
                   calibrate_resolution=R)
    return out


def bake(name, scene, settings):
    solve(scene, Settings(**{**settings.__dict__, "max_shots": 1}))  # JIT warm-up
    t0 = time.perf_counter()
    sol = solve(scene, settings)
    total = time.perf_counter() - t0
    s = sol.stats
    out = dict(scene=name, mode=settings.visibility, hemicube_resolution=settings.hemicube_resolution,
               vertices=s["vertices"], shots=s["shots"], subsources=s["subsources"],
               bake_seconds=total, shoot_seconds=s["time_shoot_s"],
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
    ap.add_argument("--shots", type=int, default=2, help="shots per bake (default 2)")
    ap.add_argument("--resolution", type=int, default=128, help="hemicube resolution (default 128)")
    ap.add_argument("--max-rays", type=int, default=2_000_000, help="reference ray set size cap")
    ap.add_argument("--calibrate", action="store_true")
    args = ap.parse_args()
    for name in args.scenes.split(","):
        path, max_edge = SCENES[name]
        scene = read_stage(path)
        base = Settings(max_edge=max_edge, max_shots=args.shots, hemicube_resolution=args.resolution)
        print(json.dumps(reference(name, scene, base, args.max_rays, args.calibrate)), flush=True)
        ref = None
        for mode in ("rays", "hemicube+rays", "auto"):
            out, rad = bake(name, scene, Settings(**{**base.__dict__, "visibility": mode}))
            if ref is None:
                ref = rad
            out["max_relative_difference_to_rays"] = float(np.max(np.abs(rad - ref)) / max(np.max(np.abs(ref)), 1e-300))
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
