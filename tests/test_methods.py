"""The whole-solver methods (``Settings.method``: hybrid, hemicube, wallace) against analytic answers.

* furnace: a closed box, every wall emitting E = pi L_e and reflecting rho,
  has B = E / (1 - rho) everywhere (pbrt's white furnace);
* parallel squares: a black emitter (radiosity 1) over a receiver of
  reflectance 0.5; no interreflection reaches the receiver twice, so its
  radiosity is 0.5 F(point -> emitter), Howell B-3 at every point and C-11
  (0.199825) on area average (radiosity_usd.scenes.samples, numpy closed forms).

Tolerances are stated per method and setting; they are the methods' own
errors (hemicube aliasing and point sampling at the shooter's centre, Eq. 4
near the source), measured once and recorded in docs/speed_accuracy.md, with
a margin.  Where a method has a knob, the test checks that the error shrinks
as it is turned up.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from radiosity_usd.errors import SolverError
from radiosity_usd.scenes.samples import parallel_squares_form_factor, point_to_parallel_rectangle_form_factor
from radiosity_usd.solve.receivers import uniform_mesh as _mesh
from radiosity_usd.solve.methods import HemicubeScene, disk_cut, hemicube_element_form_factors, solve_wallace, wallace_vertex_form_factors
from radiosity_usd.kernels.methods import hemicube_delta_form_factors
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.settings import SOLVER_METHODS, Settings
from radiosity_usd.solve import solve

BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
INWARD = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]]
FURNACE_B = math.pi * 1.0 / (1 - 0.5)


def furnace():
    return scene_from_polygons(BOX, INWARD, reflectance=0.5, emission=1.0)


def squares(distance=1.0):
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                    [0, 0, distance], [1, 0, distance], [1, 1, distance], [0, 1, distance]], float)
    return scene_from_polygons(pts, [[0, 1, 2, 3], [4, 7, 6, 5]],
                               reflectance=[[0.5] * 3, [0.0] * 3], emission=[[0.0] * 3, [1 / math.pi] * 3])


def squares_errors(sol, distance=1.0):
    """Pointwise relative errors at the receiver's vertices and elements (centroids), and of the area mean."""
    m = sol.mesh
    rec = m.vertex_face == 0
    p = m.vertex_sample[rec]
    exact_v = 0.5 * point_to_parallel_rectangle_form_factor(p[:, :2], (0, 0), (1, 1), distance)
    vert = np.abs(sol.radiosity[rec, 1] / exact_v - 1)
    el = m.element_face == 0
    b_el = sol.radiosity[m.element_vertices[el], 1].mean(axis=1)
    mean = np.sum(m.element_area[el] * b_el) / m.element_area[el].sum()
    area = abs(mean / (0.5 * parallel_squares_form_factor(distance=distance)) - 1)
    return vert, area


def test_registry_and_settings():
    assert SOLVER_METHODS == ("hybrid", "hemicube", "wallace")
    assert Settings().method == "hybrid"
    with pytest.raises(SolverError, match="setting method must be one of hybrid, hemicube, wallace"):
        solve(furnace(), Settings(method="analytic"))


# ---------------------------------------------------------------- furnace
#: (method, settings, max |B / B_exact - 1| at the vertices); the hybrid is exact up to the tolerance
FURNACE = [
    ("hybrid", dict(max_edge=0.25, tolerance=1e-5), 5e-3),
    ("hemicube", dict(max_edge=0.25, hemicube_resolution=32), 0.025),
    ("wallace", dict(max_edge=0.25), 0.45),
]


@pytest.mark.parametrize("method,kw,bound", FURNACE)
def test_furnace_converges(method, kw, bound):
    sol = solve(furnace(), Settings(method=method, **{"tolerance": 1e-3, **kw}))
    b = sol.radiosity[sol.mesh.vertex_receiver]
    assert sol.stats["converged"] and sol.stats["method" if method != "hybrid" else "shots"]
    assert b.shape[0] == sol.mesh.n_vertices > 100
    err = np.abs(b / FURNACE_B - 1)
    assert err.max() < bound
    # the methods' errors have a sign: Eq. 4 always under-counts (row sums < 1)
    if method == "wallace":
        assert np.all(b < FURNACE_B)


def test_furnace_hemicube_element_error_shrinks_with_resolution():
    # R = 8 to 32: the item buffer's aliasing dominates; past that the point sampling at the
    # shooter's centre (near-field element pairs) sets a floor of ~0.7 % (docs/speed_accuracy.md)
    errs = []
    for r in (8, 16, 32):
        sol = solve(furnace(), Settings(method="hemicube", max_edge=0.25, tolerance=1e-3, hemicube_resolution=r))
        errs.append(np.abs(sol.element_radiosity[:, 0] / FURNACE_B - 1).mean())
    assert errs[0] > 2 * errs[1] > 4 * errs[2] * 0.9
    assert errs[2] < 0.01


def test_furnace_wallace_error_shrinks_with_disks():
    scene = furnace()
    errs = []
    for d in (1, 16, 64):
        sol = solve_wallace(scene, Settings(method="wallace", max_edge=0.1, tolerance=1e-3).resolved(scene), disks=d)
        errs.append(np.abs(sol.radiosity[sol.mesh.vertex_receiver, 0] / FURNACE_B - 1).mean())
    assert errs[0] > errs[1] > errs[2]
    assert errs[0] > 0.18 and errs[2] < 0.11


# ---------------------------------------------------------------- parallel squares
#: (method, settings, mean / max pointwise relative error at the receiver's vertices, area-mean error)
SQUARES = [
    ("hybrid", dict(), 1e-12, 1e-12, 2e-3),
    ("hemicube", dict(hemicube_resolution=128), 0.02, 0.15, 1e-3),
    ("wallace", dict(), 0.004, 0.008, 5e-3),
]


@pytest.mark.parametrize("method,kw,mean_bound,max_bound,area_bound", SQUARES)
def test_parallel_squares(method, kw, mean_bound, max_bound, area_bound):
    sol = solve(squares(), Settings(method=method, max_edge=0.1, tolerance=1e-6, **kw))
    vert, area = squares_errors(sol)
    assert vert.mean() < mean_bound and vert.max() < max_bound
    assert area < area_bound


def test_parallel_squares_hemicube_error_halves_as_resolution_doubles():
    # the receiving elements are ~1.6 pixels wide at R = 32: aliasing error ~ 1 / R
    # (R = 16 is luckily dithered by the lattice of shooters; see docs/speed_accuracy.md)
    errs = []
    for r in (32, 64, 128):
        sol = solve(squares(), Settings(method="hemicube", max_edge=0.1, tolerance=1e-6, hemicube_resolution=r))
        m = sol.mesh
        el = np.nonzero(m.element_face == 0)[0]
        c = m.ref_points[m.vertex_point[m.element_vertices[el]]].mean(axis=1)
        exact = 0.5 * point_to_parallel_rectangle_form_factor(c[:, :2], (0, 0), (1, 1), 1.0)
        errs.append(np.abs(sol.element_radiosity[el, 1] / exact - 1).mean())
    assert errs[0] > 1.6 * errs[1] > 1.6 ** 2 * errs[2]


# ---------------------------------------------------------------- the pieces
def test_delta_form_factors_sum_to_one():
    for r, tol in ((16, 3e-3), (64, 2e-4), (256, 2e-5)):
        s = hemicube_delta_form_factors(r).sum()
        assert 1.0 < s < 1.0 + tol
    d = hemicube_delta_form_factors(16)
    assert np.all(d[1:, :8] == 0) and np.all(d[1:, 8:] > 0) and np.all(d[0] > 0)


def test_hemicube_rows_in_a_closed_box():
    # every pixel of a hemicube inside a closed box sees a wall: rows sum to the delta sum,
    # within the pixels lost at the seams
    scene = furnace()
    s = Settings(max_edge=0.25).resolved(scene)
    mesh = _mesh(scene, s)
    hs = HemicubeScene(scene, mesh)
    for r in (16, 64):
        F = hemicube_element_form_factors(hs, np.arange(mesh.n_elements), r, s.ray_epsilon)
        rows = F.sum(axis=1)
        total = hemicube_delta_form_factors(r).sum()
        assert np.all(F >= 0) and np.all(F <= 1)
        assert np.all(rows <= total + 1e-12) and np.all(rows > 0.99)


def test_double_sided_receiver_gets_light_on_the_side_facing_the_shooter():
    # an emitter above a double-sided plate above a floor: the plate's top side is lit, its
    # bottom side only by the floor, which sees no light (the plate covers the emitter fully)
    pts = np.array([[0, 0, 2], [1, 0, 2], [1, 1, 2], [0, 1, 2],
                    [-1, -1, 1], [2, -1, 1], [2, 2, 1], [-1, 2, 1],
                    [-1, -1, 0], [2, -1, 0], [2, 2, 0], [-1, 2, 0]], float)
    scene = scene_from_polygons(pts, [[0, 3, 2, 1], [4, 5, 6, 7], [8, 9, 10, 11]],
                                reflectance=[[0.0] * 3, [0.5] * 3, [0.5] * 3],
                                emission=[[1.0] * 3, [0.0] * 3, [0.0] * 3], double_sided=[False, True, False])
    for method in ("hemicube", "wallace"):
        extra = dict(hemicube_resolution=64) if method == "hemicube" else {}
        sol = solve(scene, Settings(method=method, max_edge=0.5, tolerance=1e-6, **extra))
        m = sol.mesh
        top = (m.vertex_face == 1) & (m.vertex_side == 0)
        bottom = (m.vertex_face == 1) & (m.vertex_side == 1)
        floor = m.vertex_face == 2
        assert sol.radiosity[top, 0].min() > 0.01
        assert np.all(sol.radiosity[bottom, 0] == 0) and np.all(sol.radiosity[floor, 0] == 0)


def test_disk_cut_tiles_the_patch():
    scene = squares()
    mesh = _mesh(scene, Settings(max_edge=0.1).resolved(scene))
    p = int(np.nonzero(mesh.patch_face == 1)[0][0])
    area = mesh.element_area[mesh.patch_leaf_start[p]:mesh.patch_leaf_stop[p]].sum()
    for d in (1, 2, 9, 16, 10_000):
        cut = disk_cut(mesh, p, d)
        assert np.isclose(mesh.node_area[cut].sum(), area)
        n_el = mesh.patch_leaf_stop[p] - mesh.patch_leaf_start[p]
        assert cut.size == min(max(d, 2), n_el) or (d == 9 and cut.size in (9, 10))


def test_wallace_form_factors_are_at_most_one_and_eq_4_far_away():
    scene = squares()
    s = Settings(max_edge=0.1).resolved(scene)
    mesh = _mesh(scene, s)
    p = int(np.nonzero(mesh.patch_face == 1)[0][0])
    rec = mesh.vertex_face == 0
    exact = point_to_parallel_rectangle_form_factor(mesh.vertex_sample[rec, :2], (0, 0), (1, 1), 1.0)
    prev = None
    for d in (1, 4, 64):
        f = wallace_vertex_form_factors(scene, mesh, s, p, disks=d)
        assert np.all(f >= 0) and np.all(f <= 1)
        err = np.abs(f[rec] / exact - 1).mean()
        assert prev is None or err < prev
        prev = err
    assert prev < 5e-3


def test_results_do_not_depend_on_thread_count():
    import numba

    saved = numba.get_num_threads()
    if saved < 2:
        pytest.skip("one thread only")
    scene = squares()
    out = []
    try:
        for t in (1, saved):
            numba.set_num_threads(t)
            out.append([solve(scene, Settings(method=m, max_edge=0.2, tolerance=1e-6, **extra)).radiosity
                        for m, extra in (("hemicube", dict(hemicube_resolution=32)), ("wallace", {}))])
    finally:
        numba.set_num_threads(saved)
    for a, b in zip(*out):
        assert np.array_equal(a, b)


# ---------------------------------------------------------------- through USD
def test_bake_method_from_cli_flag_and_stage(tmp_path):
    from radiosity_usd.api import bake, resolve_bake_settings
    from radiosity_usd.cli import build_parser
    from radiosity_usd.scenes.samples import furnace_box
    from radiosity_usd.io.usd_view import open_stage, read_radiance_by_prim

    src = furnace_box(tmp_path / "box.usda")
    args = build_parser().parse_args(["bake", str(src), "-o", "x.usda", "--method", "hemicube"])
    assert args.method == "hemicube"
    with pytest.raises(SystemExit):  # argparse: not a choice
        build_parser().parse_args(["bake", str(src), "-o", "x.usda", "--method", "analytic"])
    out = tmp_path / "hc.usda"
    result = bake(str(src), str(out), overrides={"method": "hemicube", "max_edge": 0.34, "hemicube_resolution": 16})
    assert result.stats["method"] == "hemicube"
    (values,) = read_radiance_by_prim(open_stage(out)).values()
    assert np.abs(values * math.pi / FURNACE_B - 1).max() < 0.1
    # the stage's RadiositySettings chooses the method; an override beats it
    text = src.read_text().replace('def Xform "World"', 'def RadiositySettings "Settings"\n{\n    token method = "wallace"\n}\n\ndef Xform "World"', 1)
    staged = tmp_path / "staged.usda"
    staged.write_text(text)
    assert resolve_bake_settings(str(staged))[0].method == "wallace"
    assert resolve_bake_settings(str(staged), {"method": "hybrid"})[0].method == "hybrid"


# ---------------------------------------------------------------- stability where methods fail (thesis ch. 3)
def _rect(x0, x1, y0, y1, z, down):
    q = [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]
    return q[::-1] if down else q


def place_near():
    """Receivers at normalised distance 0.1 (< 0.3) below a unit emitter: Howell B-3."""
    return _two_rects(_rect(-1, 1, -1, 1, 0.0, False), _rect(-0.5, 0.5, -0.5, 0.5, 0.1, True))


def place_aspect_1_9():
    """A 3 x 1/3 emitter (aspect 1:9, area 1) 0.2 above a receiver plane: Howell B-3."""
    return _two_rects(_rect(-2, 2, -0.6, 0.6, 0.0, False), _rect(-1.5, 1.5, -1 / 6, 1 / 6, 0.2, True))


def place_edge():
    """A wall standing on the emitter's edge: its bottom vertices lie on the source's plane and edge (r -> 0)."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]], float)
    return scene_from_polygons(pts, [[0, 1, 2, 3], [4, 7, 6, 5]],
                               reflectance=[[0.0] * 3, [0.5] * 3], emission=[[1 / math.pi] * 3, [0.0] * 3]), None


def _two_rects(receiver, emitter):
    pts = np.array(receiver + emitter, float)
    scene = scene_from_polygons(pts, [[0, 1, 2, 3], [4, 5, 6, 7]],
                                reflectance=[[0.5] * 3, [0.0] * 3], emission=[[0.0] * 3, [1 / math.pi] * 3])
    return scene, None


def place_blocker(tmp_path_factory, shift=0.0):
    """samples' emitter_with_blocker (§3.3), the receiver's reflectance set to 0.5; exact by polygon clipping."""
    from radiosity_usd.scenes.samples import emitter_with_blocker
    from radiosity_usd.io.usd_reader import read_stage

    path = emitter_with_blocker(tmp_path_factory.mktemp("blocker") / "b.usda", blocker_shift=shift, receiver_divisions=4)
    scene = read_stage(path)
    z = np.array([scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]], 2].mean()
                  for f in range(scene.n_faces)])
    scene.face_reflectance[np.isclose(z, 1.0)] = 0.5
    poly = lambda f: scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]  # noqa: E731
    src = poly(int(np.nonzero(np.isclose(z, 0.0))[0][0]))
    blk = poly(int(np.nonzero(np.isclose(z, 0.25))[0][0]))
    return scene, (src, blk)


def exact_received(sol, blocker):
    """Exact B = E + rho E F at every reflecting vertex (one bounce: the emitters are black, nothing else
    reflects back), with F from tests/exact_reference.py (Lambert's contour integral, exact clipping)."""
    from exact_reference import polygon_form_factor, visible_form_factors

    m, scene = sol.mesh, sol.scene
    lit = np.nonzero(m.vertex_reflectance[:, 0] > 0)[0]
    emitters = [f for f in range(scene.n_faces) if scene.face_emission[f, 0] > 0]
    out = m.vertex_emission.copy()
    for f in emitters:
        poly = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        e = math.pi * scene.face_emission[f, 0]
        if blocker is None:
            ff = np.array([polygon_form_factor(m.vertex_sample[v], m.vertex_normal[v], poly)
                           if np.dot(np.cross(poly[1] - poly[0], poly[2] - poly[0]), m.vertex_sample[v] - poly[0]) > 0
                           else 0.0 for v in lit])
        else:
            ff = visible_form_factors(m.vertex_sample[lit], m.vertex_normal[lit], *blocker)
        out[lit] += (m.vertex_reflectance[lit] * e) * ff[:, None]
    return out, lit


#: (name, builder, settings of the hybrid default run)
PLACES = {
    "near (distance 0.1)": place_near,
    "aspect 1:9": place_aspect_1_9,
    "on the source's plane / edge": place_edge,
}

#: the methods as run at every place (hemicube at the §3.4-breaking resolution 16 too)
PLACE_METHODS = {
    "hybrid": dict(method="hybrid"),
    "hybrid, penumbra off": dict(method="hybrid", penumbra="off"),
    "hybrid, hemicube+rays R=16": dict(method="hybrid", visibility="hemicube+rays", hemicube_resolution=16),
    "hemicube R=16": dict(method="hemicube", hemicube_resolution=16),
    "wallace": dict(method="wallace"),
}
#: also in the slow run that prints the table of docs/speed_accuracy.md
PLACE_METHODS_SLOW = dict(PLACE_METHODS, **{"hemicube R=64": dict(method="hemicube", hemicube_resolution=64),
                                             "wallace N=64": dict(method="wallace", disks=64),
                                             "hybrid, penumbra sampled 0.005": dict(method="hybrid", penumbra="sampled",
                                                                                     penumbra_tolerance=0.005)})


#: element edge at the failure places (m)
PLACE_EDGE = 0.2


def place_errors(scene, blocker, kw, max_edge):
    kw = dict(kw)
    disks = kw.pop("disks", None)
    settings = Settings(tolerance=1e-6, max_edge=max_edge, **kw)
    if disks is not None:
        sol = solve_wallace(scene, settings.resolved(scene), disks=disks)
    else:
        sol = solve(scene, settings)
    sol.scene = scene
    b = sol.radiosity
    assert np.all(np.isfinite(b)) and np.all(b >= 0)
    exact, lit = exact_received(sol, blocker)
    sig = exact[lit, 0] > 1e-3 * exact[lit, 0].max()
    rel = np.abs(b[lit, 0][sig] / exact[lit, 0][sig] - 1)
    return sol, rel


def build_place_table(tmp_path_factory, methods):
    scenes = {name: build() for name, build in PLACES.items()}
    scenes["partial blocking"] = place_blocker(tmp_path_factory)
    scenes["shifted blocking"] = place_blocker(tmp_path_factory, 0.25)
    table = {}
    for name, (scene, blocker) in scenes.items():
        for label, kw in methods.items():
            sol, rel = place_errors(scene, blocker, kw, PLACE_EDGE)
            table[name, label] = (float(rel.mean()), float(rel.max()), sol)
    return table


@pytest.fixture(scope="module")
def place_table(tmp_path_factory):
    return build_place_table(tmp_path_factory, PLACE_METHODS)


def test_every_method_is_finite_and_non_negative_where_chapter_3_says_methods_fail(place_table):
    for (name, label), (mean, mx, sol) in place_table.items():
        assert np.isfinite(mean) and np.isfinite(mx), (name, label)
        # every vertex gets at most what a form factor of 1 would give it
        m = sol.mesh
        bound = m.vertex_emission + m.vertex_reflectance * math.pi * (1 / math.pi) * (1 + 3e-3)
        assert np.all(sol.radiosity <= bound + 1e-12), (name, label)


@pytest.mark.parametrize("place", list(PLACES))
def test_hybrid_default_is_exact_without_blocking(place_table, place):
    # form factors add over subsources, and the per-receiver descent (§3.4) keeps every pair
    # in Baum's exact formula: only rounding remains
    for label in ("hybrid", "hybrid, hemicube+rays R=16"):
        mean, mx, _ = place_table[place, label]
        assert mx < 1e-6, (place, label, mx)


@pytest.mark.parametrize("place", ["partial blocking", "shifted blocking"])
def test_hybrid_default_meets_one_percent_under_partial_blocking(place_table, place):
    # the default (penumbra "exact"): where one ray per subsource sees some of the shot's
    # subsources and not others, the vertex and two rings of its neighbours get the visible part of
    # every subsource by clipping (kernels/shadow_clip.py); the reference is tests/exact_reference.py
    mean, mx, sol = place_table[place, "hybrid"]
    assert mx < 0.01 and mean < 0.002, (mean, mx)
    assert sol.stats["penumbra_vertex_shots"] > 0 and sol.stats["penumbra_clip_fallbacks"] == 0
    # one ray per subsource (penumbra off) counts a subsource in the penumbra all or nothing
    m0, x0, _ = place_table[place, "hybrid, penumbra off"]
    assert m0 > 0.02 and x0 > 0.1, (m0, x0)
    # the hemicube pre-test at R = 16 changes nothing: it only decides pairs it is sure of, and
    # flags the same penumbra vertices
    _, _, sol2 = place_table[place, "hybrid, hemicube+rays R=16"]
    np.testing.assert_array_equal(sol2.radiosity, sol.radiosity)


def test_one_ray_per_subsource_meets_one_percent_under_blocking_with_finer_subsources(tmp_path_factory):
    # penumbra "off": finer subsources are the only way to a smaller error
    scene, blocker = place_blocker(tmp_path_factory)
    # the guidelines' power share down to 0.2 %, then every element its own subsource
    errs = []
    for kw in (dict(), dict(max_subsource_power=0.002), dict(max_subsource_power=0.0005, max_subsource_edge=1e-9)):
        _, rel = place_errors(scene, blocker, dict(method="hybrid", penumbra="off", **kw), PLACE_EDGE)
        errs.append((rel.mean(), rel.max()))
    assert errs[0][0] > errs[1][0] > errs[2][0]
    assert errs[2][0] < 0.01 and errs[2][1] < 0.02


#: the penumbra refinement's setting that the docs quote for 1 % under partial blocking
PENUMBRA_TOLERANCE = 0.005


@pytest.mark.parametrize("shift", [0.0, 0.25], ids=["partial blocking", "shifted blocking"])
def test_sampled_penumbra_refinement_meets_one_percent_under_partial_blocking(tmp_path_factory, shift):
    # subsources on the shadow's edge cut where their visibility is partial (kernels/shoot.py
    # refine_penumbrae): every receiving vertex within 1 % of the exact clipped answer
    scene, blocker = place_blocker(tmp_path_factory, shift)
    _, coarse = place_errors(scene, blocker, dict(method="hybrid", penumbra="off"), PLACE_EDGE)
    sol, rel = place_errors(scene, blocker, dict(method="hybrid", penumbra="sampled",
                                                 penumbra_tolerance=PENUMBRA_TOLERANCE), PLACE_EDGE)
    assert rel.max() < 0.01 and rel.mean() < 0.002, (rel.mean(), rel.max())
    assert coarse.max() > 0.1  # one ray per subsource is far off here, so the test can tell
    assert sol.stats["penumbra_vertex_shots"] > 0
    # the hemicube pre-test flags the same penumbra vertices, so the answer is the same
    sol2, rel2 = place_errors(scene, blocker, dict(method="hybrid", penumbra="sampled",
                                                   penumbra_tolerance=PENUMBRA_TOLERANCE,
                                                   visibility="hemicube+rays", hemicube_resolution=16), PLACE_EDGE)
    np.testing.assert_array_equal(sol2.radiosity, sol.radiosity)


def test_penumbra_form_factor_converges_to_brute_force_and_is_exact_when_unblocked():
    # the kernel alone, on the §3.3 scene: a unit square source at z = 0, the square blocker
    # at z = 0.25, a receiving point at z = 1 looking down; against a 1500 x 1500 midpoint
    # quadrature of the point-to-area kernel with an exact segment/square test per sample
    from radiosity_usd.accel import build_bsp
    from radiosity_usd.kernels.shoot import penumbra_form_factor

    blk = np.array([[-0.25, 0.25, 0.25], [0.25, 0.25, 0.25], [0.25, -0.25, 0.25], [-0.25, -0.25, 0.25]])
    src = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0.0]])
    far = blk + [0.0, 0.0, 5.0]  # the same square out of the way
    p = np.array([0.09375, 0.28125, 1.0])
    N = 1500
    g = -0.5 + (np.arange(N) + 0.5) / N
    X, Y = np.meshgrid(g, g)
    q = np.stack([X.ravel(), Y.ravel(), np.zeros(N * N)], -1)
    d = p - q
    r2 = (d * d).sum(1)
    kernel = d[:, 2] ** 2 / (np.pi * r2 * r2) / (N * N)
    hit = q + ((0.25 - q[:, 2]) / d[:, 2])[:, None] * d
    shadow = (np.abs(hit[:, 0]) < 0.25) & (np.abs(hit[:, 1]) < 0.25)
    visible, unblocked = kernel[~shadow].sum(), kernel.sum()

    def ff(square, f_cut):
        packed = build_bsp(square, np.array([[0, 1, 2], [0, 2, 3]], np.int32)).packed()
        total, rays = 0.0, 0
        D = 8
        for tri in (src[[0, 1, 2]], src[[0, 2, 3]]):
            f, r = penumbra_form_factor(np.ascontiguousarray(tri), 8 * f_cut, f_cut, D, 6, *p, 0.0, 0.0, -1.0, 1e-9,
                                        *packed, np.empty((3 * D + 2, 3, 3)), np.empty(3 * D + 2, np.int32),
                                        np.empty((3 * D + 2, 3), np.int8), np.empty((4, 3)), np.empty((8, 3)))
            total += f
            rays += r
        return total, rays

    errors = []
    for share in (0.01, 0.002, 0.0005):
        f, rays = ff(blk, share * unblocked)
        errors.append(abs(f / visible - 1))
    assert errors[0] > errors[2] and errors[2] < 2e-3, errors
    f, rays = ff(far, 0.002 * unblocked)
    assert f == pytest.approx(unblocked, rel=1e-5)  # Baum's formula adds up over the pieces


def test_penumbra_settings_are_validated():
    scene, _ = PLACES["near (distance 0.1)"]()
    for bad in (-0.1, 0.0, 1.0, float("nan")):
        with pytest.raises(SolverError, match="penumbra_tolerance"):
            Settings(penumbra_tolerance=bad).resolved(scene)
    with pytest.raises(SolverError, match="penumbra must be one of exact, sampled, off"):
        Settings(penumbra="clipped").resolved(scene)


@pytest.mark.slow
def test_methods_errors_at_the_failure_places_are_recorded(tmp_path_factory):
    # the numbers docs/speed_accuracy.md quotes (printed with -s); also: the approximate methods fail
    # where chapter 3 says they do
    place_table = build_place_table(tmp_path_factory, PLACE_METHODS_SLOW)
    for (name, label), (mean, mx, _) in sorted(place_table.items()):
        print(f"{name:30s} {label:28s} mean {100 * mean:7.3f} %  max {100 * mx:7.2f} %")
    assert place_table["near (distance 0.1)", "wallace"][0] > 0.05  # Eq. 4 near the source
    assert place_table["on the source's plane / edge", "wallace"][1] > 0.3
    assert place_table["partial blocking", "hemicube R=16"][1] > 0.1
    for place in PLACES:
        assert place_table[place, "hybrid"][1] < 1e-6


def test_exact_reference_matches_the_closed_form_of_the_blocker_scene():
    # tests/exact_reference.py (polygon clipping + Lambert's contour integral) against the
    # rectangle closed forms of radiosity_usd.scenes.samples (Howell B-3 by inclusion-exclusion)
    from exact_reference import polygon_form_factor, visible_form_factors
    from radiosity_usd.scenes.samples import emitter_with_blocker_irradiance

    rng = np.random.default_rng(3)
    xy = rng.uniform(-1.5, 1.5, (120, 2))
    p = np.column_stack([xy, np.ones(len(xy))])
    n = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    src = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
    for shift in (0.0, 0.25):
        blk = np.array([[-0.25, -0.25, 0.25], [0.25, -0.25, 0.25], [0.25, 0.25, 0.25], [-0.25, 0.25, 0.25]]) + [shift, 0, 0]
        f = visible_form_factors(p, n, src, blk)
        np.testing.assert_allclose(f, emitter_with_blocker_irradiance(xy, blocker_shift=shift)[:, 0], atol=1e-12)
    # a receiver tilted so that its plane cuts the source counts only the part in front of it
    half = polygon_form_factor(np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.0]), src)
    assert 0 < half < 0.5 * polygon_form_factor(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, -1.0]), src)


# ---------------------------------------------------------------- the chart
def test_pareto_front_by_hand():
    from radiosity_usd.chart import pareto_front

    t = [1.0, 2.0, 3.0, 0.5, 2.0, 4.0]
    e = [0.5, 0.2, 0.3, 0.9, 0.2, 0.01]
    # 3 (slower and worse than 2), 5 (a tie with 2) are not on the front
    assert pareto_front(t, e).tolist() == [True, True, False, True, False, True]


def test_chart_writes_png_and_svg(tmp_path):
    pytest.importorskip("matplotlib")
    from radiosity_usd.chart import plot_speed_accuracy
    from radiosity_usd.errors import RadiosityError

    recs = [dict(scene=s, method=m, label=f"{m}{i}", time_s=0.1 * (i + 1) * (3 if m == "hemicube" else 1),
                 mean_relative_error=0.1 / (i + 1), max_relative_error=0.5, mean_delta_e2000=1.0)
            for s in ("furnace", "squares") for m in ("hybrid", "hemicube") for i in range(3)]
    paths = plot_speed_accuracy(recs, [tmp_path / "c.png", tmp_path / "c.svg"])
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = paths[1].read_text()
    assert "<svg" in svg and "Pareto front" in svg and "hemicube" in svg
    with pytest.raises(RadiosityError, match="format"):
        plot_speed_accuracy(recs, [tmp_path / "c.jpg"])


def test_chart_command_is_registered_and_needs_the_benchmark(tmp_path):
    from radiosity_usd.cli import chart as cli_chart
    from radiosity_usd.cli import build_parser
    from radiosity_usd.errors import RadiosityError

    args = build_parser().parse_args(["chart", "--quick", "--scenes", "furnace", "-o", str(tmp_path / "x")])
    assert args.command == "chart" and args.quick and args.scenes == ["furnace"]
    assert cli_chart.SCRIPT.is_file()
    with pytest.raises(RadiosityError, match="source checkout"):
        cli_chart._load(tmp_path / "missing.py")


@pytest.mark.parametrize("method,disks,low", [("hybrid", None, 0.999), ("wallace", None, 0.8), ("wallace", 1, 0.6),
                                              ("wallace", 16, 0.8)])
def test_closed_box_one_shot_row_sums_to_at_most_one(method, disks, low):
    # the floor emits (black), the five other walls reflect 0.5; after the floor's one shot the
    # power the walls received, over 0.5 E A_floor, is the floor's row sum of form factors
    # (as the vertex values are interpolated over the elements): at most 1
    le = [[1 / math.pi] * 3] + [[0.0] * 3] * 5
    rho = [[0.0] * 3] + [[0.5] * 3] * 5
    scene = scene_from_polygons(BOX, INWARD, reflectance=rho, emission=le)
    settings = Settings(method=method, max_edge=0.125, max_shots=1)
    if disks is None:
        sol = solve(scene, settings)
    else:
        sol = solve_wallace(scene, settings.resolved(scene), disks=disks)
    m = sol.mesh
    walls = m.element_face > 0
    power = np.sum(m.element_area[walls] * sol.radiosity[m.element_vertices[walls], 0].mean(axis=1))
    row = power / (0.5 * 1.0 * 1.0)
    assert sol.stats["shots"] == 1
    assert low < row <= 1.0 + 1e-9
