"""Speed against accuracy of the whole-solver methods (hybrid, hemicube, wallace) on scenes with known answers.

    .venv/bin/python benchmarks/speed_accuracy.py [--quick] [--scenes furnace squares blocker cornell]
                                                  [-o docs/images/speed_accuracy] [--json out/speed_accuracy.json]
    radiosity-usd chart ...          (the same, through the CLI)

Scenes and references (all at the receiving vertices' sample points):

* ``furnace``: the closed unit box, every wall L_e = 1, rho = 0.5: B = 2 pi exactly;
* ``squares``: unit emitter (radiosity 1, black) 1 above a unit receiver of
  rho = 0.5: B = 0.5 F(point -> emitter), Howell B-3 (radiosity_usd.scenes.samples);
* ``blocker``: samples/emitter_blocker.usda (thesis §3.3) with the receiver's
  reflectance set to 0.5 (the file's is 0: it only records light): B = 0.5 E F
  of the visible part of the emitter, computed per vertex by exact polygon
  clipping (tests/exact_reference.py, independent numpy code) and Baum's /
  Lambert's contour formula;
* ``cornell``: the pre-meshed Cornell box of ``benchmarks/reference_scenes.py``
  (walls of 8 x 8 quads, blocks standing on the floor, the light in a hole of the
  ceiling) against Radiance (an independent renderer): the values stored in
  ``tests/data/references/cornell_premeshed.npz`` by ``benchmarks/accuracy.py
  --store`` at 400 of its input vertices (every mesh has them; each stored point is
  matched to the nearest sample point of its face, ``accuracy.stored_vertices``).
  Only those vertices are compared.  Not a converged run of this solver, which
  would share its biases.

Sweeps: hemicube resolution (hemicube), disks per source (wallace), subsource
limits (hybrid: ``max_subsource_edge``, ``near_distance``) and mesh density
(``max_edge``, every method).  Each point records wall time of ``solve``
(meshing included; kernels compiled beforehand), mean / max relative error of
luminance over vertices whose reference exceeds 1e-3 of the scene's 99th
percentile, and mean CIE ΔE2000 (colour-science) of the values tone-mapped
by the reference's 99th-percentile luminance to white.  Writes JSON and the
chart (radiosity_usd.chart) as PNG and SVG.  Timings are of one run each on
a shared machine: compare methods within one run, as ratios.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from exact_reference import visible_form_factors  # noqa: E402

from radiosity_usd.chart import plot_speed_accuracy  # noqa: E402
from radiosity_usd.compare import delta_e2000  # noqa: E402
from radiosity_usd.scenes.samples import point_to_parallel_rectangle_form_factor  # noqa: E402
from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.meshing import LUMINANCE  # noqa: E402
from radiosity_usd.solve.methods import solve_wallace  # noqa: E402
from radiosity_usd.scene import scene_from_polygons  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve

BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
INWARD = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]]

#: the Cornell box's reference: Radiance values stored by benchmarks/accuracy.py --store
CORNELL_REFERENCE = dict(scene="cornell_premeshed", renderer="Radiance (rtrace, benchmarks/radiance_reference.py)",
                         values="tests/data/references/cornell_premeshed.npz")


# ------------------------------------------------------------------ scenes and references
def furnace_scene():
    scene = scene_from_polygons(BOX, INWARD, reflectance=0.5, emission=1.0)
    return scene, lambda sol: np.full((sol.mesh.n_vertices, 3), 2 * math.pi)


def squares_scene():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    scene = scene_from_polygons(pts, [[0, 1, 2, 3], [4, 7, 6, 5]],
                                reflectance=[[0.5] * 3, [0.0] * 3], emission=[[0.0] * 3, [1 / math.pi] * 3])

    def reference(sol):
        m = sol.mesh
        out = m.vertex_emission.copy()  # the black emitter keeps its radiosity 1
        rec = m.vertex_face == 0
        f = point_to_parallel_rectangle_form_factor(m.vertex_sample[rec, :2], (0, 0), (1, 1), 1.0)
        out[rec] += (0.5 * f)[:, None]
        return out

    return scene, reference


def blocker_scene():
    scene = read_stage(ROOT / "samples" / "emitter_blocker.usda")
    e_face = np.nonzero(scene.face_emission.max(axis=1) > 0)[0]
    assert e_face.size == 1
    face_z = np.array([scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]], 2].mean()
                       for f in range(scene.n_faces)])
    receiver = np.isclose(face_z, 1.0)
    blocker = np.nonzero(np.isclose(face_z, 0.25))[0]
    scene.face_reflectance[receiver] = 0.5
    poly = lambda f: scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]  # noqa: E731
    source, block = poly(e_face[0]), poly(blocker[0])
    radiosity = math.pi * float(scene.face_emission[e_face[0]].max())

    def reference(sol):
        m = sol.mesh
        out = m.vertex_emission.copy()  # emitter: its own radiosity; blocker: black
        rec = np.nonzero(m.vertex_receiver & (m.vertex_reflectance[:, 0] > 0))[0]
        f = visible_form_factors(m.vertex_sample[rec], m.vertex_normal[rec], source, block)
        out[rec] = (0.5 * radiosity * f)[:, None]
        return out

    return scene, reference


def cornell_scene(log):
    import accuracy
    import reference_scenes

    d = Path(tempfile.mkdtemp(prefix="speed_accuracy_"))
    scene = read_stage(reference_scenes.cornell_premeshed(d / "cornell_premeshed.usda"))
    ref = np.load(ROOT / CORNELL_REFERENCE["values"])
    spread = float(np.mean((ref["standard_error"] @ LUMINANCE) / np.maximum(ref["radiosity"] @ LUMINANCE, 1e-30)))
    log(f"cornell reference: Radiance at {len(ref['points'])} input vertices, {int(ref['repeats'])} paths each, "
        f"mean relative standard error {spread:.2%}")

    def reference(sol):
        out = np.full((sol.mesh.n_vertices, 3), np.nan)
        out[accuracy.stored_vertices(sol.mesh, ref["points"], ref["faces"])] = ref["radiosity"]
        return out

    return scene, reference


# ------------------------------------------------------------------ sweeps
def sweeps(scene_name: str, quick: bool):
    """[(method, label, settings kwargs, disks)] for one scene: every knob at the first mesh
    density, the methods' defaults (hemicube R = 64) at the finer ones."""
    h = {"furnace": (0.25, 0.125), "squares": (0.1, 0.05), "blocker": (0.25, 0.125), "cornell": (0.108, 0.054)}[scene_name]
    res = (16, 32, 64) if quick or scene_name == "cornell" else (16, 32, 64, 128)
    disks = (1, 4, 16) if quick else (1, 4, 16, 64)
    out = []
    for i, he in enumerate(h[:1] if quick else h):
        tag = f"h={he:g}"
        out.append(("hybrid", tag, dict(max_edge=he), None))
        if i == 0:
            for share in (0.01, 0.002):
                out.append(("hybrid", f"{tag} P<{share:.1%}", dict(max_edge=he, max_subsource_power=share), None))
            out.append(("hybrid", f"{tag} near 3", dict(max_edge=he, near_distance=3.0), None))
            # the penumbra modes: one ray per subsource, and the sampled refinement (the default
            # clips exactly, kernels/shadow_clip.py)
            out.append(("hybrid", f"{tag} penumbra off", dict(max_edge=he, penumbra="off"), None))
            for tol in (0.02, 0.005) if quick else (0.02, 0.005, 0.002):
                out.append(("hybrid", f"{tag} sampled {tol:g}", dict(max_edge=he, penumbra="sampled",
                                                                     penumbra_tolerance=tol), None))
        # the hemicube shoots every element many times: on the finer Cornell mesh that takes minutes
        for r in res if i == 0 else (() if scene_name == "cornell" else (64,)):
            out.append(("hemicube", f"{tag} R={r}", dict(max_edge=he, hemicube_resolution=r), None))
        for d in disks if i == 0 else (16,):
            out.append(("wallace", f"{tag} N={d}", dict(max_edge=he), d))
        out.append(("wallace", f"{tag} §3.4", dict(max_edge=he), None))
    return out


def errors(values, reference):
    """mean / max relative error of luminance, mean ΔE2000 after tone mapping, over significant vertices."""
    lv, lr = values @ LUMINANCE, reference @ LUMINANCE
    top = float(np.nanpercentile(lr, 99))
    sig = np.isfinite(lr) & (lr > 1e-3 * top)
    rel = np.abs(lv[sig] - lr[sig]) / lr[sig]
    # the 99th percentile too: on the Cornell box the maximum sits at vertices on the blocks' contact
    # lines, where point radiosity jumps and coarse and fine meshes sample opposite sides
    scale = 1.0 / top
    de = delta_e2000(values[sig] * scale, reference[sig] * scale)
    return dict(mean_relative_error=float(rel.mean()), max_relative_error=float(rel.max()),
                p99_relative_error=float(np.percentile(rel, 99)),
                mean_delta_e2000=float(de.mean()), compared_vertices=int(sig.sum()))


def run_point(scene, reference, method, kw, disks, tolerance):
    settings = Settings(method=method, tolerance=tolerance, **kw)
    t = time.perf_counter()
    if method == "wallace" and disks is not None:
        sol = solve_wallace(scene, settings.resolved(scene), disks=disks)
    else:
        sol = solve(scene, settings)
    dt = time.perf_counter() - t
    # compare where light is received and reflected (emitters' own radiosity is exact in every method)
    rec = sol.mesh.vertex_receiver & (sol.mesh.vertex_reflectance @ LUMINANCE > 0)
    ref = reference(sol)
    return dict(time_s=dt, vertices=sol.mesh.n_vertices, elements=sol.mesh.n_elements,
                shots=int(sol.stats.get("shots", 0)), rays=int(sol.stats.get("rays", 0)),
                converged=bool(sol.stats.get("converged", True)),
                **errors(sol.radiosity[rec], ref[rec]))


def warm_up():
    """Compile every kernel on a tiny scene so that no timing includes numba compilation."""
    scene, _ = squares_scene()
    for m in ("hybrid", "hemicube", "wallace"):
        extra = dict(hemicube_resolution=16) if m == "hemicube" else {}  # a setting a method does not use is refused
        solve(scene, Settings(method=m, max_edge=0.5, tolerance=0.5, **extra))
    solve_wallace(scene, Settings(max_edge=0.5, tolerance=0.5).resolved(scene), disks=2)


def _write_json(path: Path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


SCENES = ("furnace", "squares", "blocker", "cornell")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="speed_accuracy", description=__doc__.split("\n")[0])
    p.add_argument("--scenes", nargs="+", choices=SCENES, default=list(SCENES))
    p.add_argument("--quick", action="store_true", help="a small sweep (about a minute)")
    p.add_argument("--tolerance", type=float, default=1e-3, help="unshot-power tolerance of every run (default 1e-3)")
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "images" / "speed_accuracy"),
                   help="chart path without suffix; .png and .svg are written (default docs/images/speed_accuracy)")
    p.add_argument("--json", default=None, help="results JSON (default: OUTPUT.json)")
    p.add_argument("--metric", default="mean_relative_error",
                   choices=("mean_relative_error", "max_relative_error", "mean_delta_e2000"))
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)

    def log(msg):
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    warm_up()
    records = []
    for name in args.scenes:
        scene, reference = cornell_scene(log) if name == "cornell" else globals()[f"{name}_scene"]()
        for method, label, kw, disks in sweeps(name, args.quick):
            r = run_point(scene, reference, method, kw, disks, args.tolerance)
            r.update(scene=name, method=method, label=label, settings=kw, disks=disks)
            records.append(r)
            log(f"{name:8s} {method:8s} {label:18s} {r['time_s']:8.2f} s  mean {r['mean_relative_error']:.2e}  "
                f"max {r['max_relative_error']:.2e}  dE {r['mean_delta_e2000']:.3f}")
    out = Path(args.output)
    json_path = Path(args.json) if args.json else out.with_suffix(".json")
    _write_json(json_path, dict(tolerance=args.tolerance, quick=args.quick, cornell_reference=CORNELL_REFERENCE,
                                cpu_count=os.cpu_count(), records=records))
    paths = plot_speed_accuracy(records, [out.with_suffix(".png"), out.with_suffix(".svg")], metric=args.metric,
                                title="Speed against accuracy (radiosity_usd, thesis ch. 3 / §4.4)")
    for path in [json_path, *paths]:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
