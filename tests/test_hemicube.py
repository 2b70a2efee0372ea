"""The hemicube item buffer and the §4.1 pre-test (issue 3): the buffer against
a naive per-pixel ray cast, the pre-test against pure rays, and the visibility
modes against each other."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest

from naive import naive_ray_triangles
from radiosity_usd.cli import build_parser
from radiosity_usd.errors import SolverError
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.accel import hemicube_item_buffer
from radiosity_usd.kernels.bsp import pack_triangles, ray_triangle_packed
from radiosity_usd.kernels.hemicube import (
    HC_INVISIBLE,
    HC_VISIBLE,
    classify_vertex,
    face_axes,
    hemicube_frame,
)
from radiosity_usd.kernels.shoot import pretest_and_rays
from radiosity_usd.meshing import build_receiver_mesh
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.solve import hybrid as solver
from radiosity_usd.accel import build_occluders, occluder_faces
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve
from radiosity_usd.solve.hybrid import HEMICUBE_INVISIBLE_RADIUS, vertex_faces, visibility_cost

SAMPLES = pathlib.Path(__file__).resolve().parents[1] / "samples"


class _Tris:
    def __init__(self, points, triangles):
        tri = np.asarray(triangles)
        self.v0 = np.ascontiguousarray(points[tri[:, 0]])
        self.e1 = np.ascontiguousarray(points[tri[:, 1]] - self.v0)
        self.e2 = np.ascontiguousarray(points[tri[:, 2]] - self.v0)


def _item_buffer(points, triangles, faces, c, n, R, near=1e-9):
    ids, _, depth, _, _ = hemicube_item_buffer(c, n, R, near, _Tris(np.asarray(points, float), triangles), faces)
    return ids[0], depth[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_item_buffer_matches_naive_ray_cast_per_pixel(seed):
    rng = np.random.default_rng(seed)
    T = 12
    points = rng.uniform(-1, 1, (3 * T, 3))
    triangles = np.arange(3 * T).reshape(T, 3)
    faces = np.arange(T) // 2  # two triangles per face id
    c = np.array([0.05, -0.02, 0.01])
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    R = 16
    ids, depth = _item_buffer(points, triangles, faces, c, n, R)
    frame = hemicube_frame(*n)
    checked = 0
    for face in range(5):
        ax = face_axes(frame, face)
        for i in range(R // 2 if face else 0, R):
            for j in range(R):
                x = -1 + (j + 0.5) * 2 / R
                y = -1 + (i + 0.5) * 2 / R
                d = x * ax[0] + y * ax[1] + ax[2]
                # a pixel centre within a hair of a triangle's edge may go either way
                t_in = naive_ray_triangles(points, triangles, c, d, edge_tol=-1e-9)
                t_out = naive_ray_triangles(points, triangles, c, d, edge_tol=1e-9)
                t_in[t_in < 1e-9] = np.inf
                t_out[t_out < 1e-9] = np.inf
                if not np.array_equal(np.isfinite(t_in), np.isfinite(t_out)):
                    continue
                k = int(np.argmin(t_in))
                want = int(faces[k]) if np.isfinite(t_in[k]) else -1
                assert ids[face, i, j] == want, (face, i, j)
                if want >= 0:
                    assert depth[face, i, j] == pytest.approx(t_in[k], rel=1e-9)
                checked += 1
    assert checked > 0.95 * 3 * R * R
    # the lower halves of the side faces lie below the subsource's plane
    assert np.all(ids[1:, : R // 2] == -1)


def test_triangle_behind_the_near_plane_is_clipped_and_edge_on_is_skipped():
    # one triangle straddling the top face's near plane (z = 0.5), one in the plane z = 0
    points = np.array([[-1, -1, 0.2], [1, -1, 0.2], [0, 1, 2.0], [-1, -1, 0.0], [1, -1, 0.0], [0, 1, 0.0]])
    ids, depth = _item_buffer(points, [[0, 1, 2], [3, 4, 5]], [7, 9], np.zeros(3), np.array([0, 0, 1.0]), 16, near=0.5)
    assert 9 not in ids
    seen = depth[ids == 7]
    assert seen.size > 0 and seen.min() >= 0.5


def _room_with_blocker():
    """A closed 2 x 2 x 1 box facing inward, a light patch in the ceiling and a
    table-like blocker partly shading the floor."""
    P = [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1],
         # light, just below the ceiling, facing down
         [0.8, 0.8, 0.99], [1.3, 0.8, 0.99], [1.3, 1.3, 0.99], [0.8, 1.3, 0.99],
         # blocker, double-sided quad at z = 0.5
         [0.5, 0.6, 0.5], [1.2, 0.6, 0.5], [1.2, 1.1, 0.5], [0.5, 1.1, 0.5]]
    F = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0],
         [8, 11, 10, 9], [12, 13, 14, 15]]
    rho = [[0.5] * 3] * 6 + [[0.0] * 3, [0.6] * 3]
    le = [[0.0] * 3] * 6 + [[2.0] * 3, [0.0] * 3]
    ds = [False] * 7 + [True]
    return scene_from_polygons(np.array(P, float), F, reflectance=rho, emission=le, double_sided=ds)


def _pairs(scene, max_edge, R, nodes=None, vis_radius=-1, seed=0, n_nodes=12):
    """Pre-test answers and ray answers over (node, vertex) pairs."""
    st = Settings(max_edge=max_edge).resolved(scene)
    mesh = build_receiver_mesh(scene, st.max_edge)
    bsp = build_occluders(scene)
    of = occluder_faces(scene)
    (vs, ve, vf), _ = vertex_faces(mesh)
    if nodes is None:
        rng = np.random.default_rng(seed)
        nodes = rng.choice(mesh.node_area.shape[0], size=n_nodes, replace=False)
    pre = np.empty(mesh.n_vertices, np.int8)
    ray = np.empty(mesh.n_vertices, np.int8)
    out_pre, out_ray = [], []
    for n in nodes:
        c, nn = mesh.node_centroid[n], mesh.node_normal[n]
        ids, tri, _, cz, cf = hemicube_item_buffer(c, nn, R, 0.5 * st.ray_epsilon, bsp, of)
        pretest_and_rays(mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver, mesh.node_points,
                         mesh.node_normal, mesh.node_centroid, mesh.node_area, np.zeros_like(mesh.node_child_count),
                         n, np.ones(mesh.node_area.shape[0]), st.ray_epsilon, *bsp.packed(), ids, tri, cz, cf, hemicube_frame(*nn)[None], R,
                         vs, ve, vf, vis_radius, HEMICUBE_INVISIBLE_RADIUS, pre, ray)
        m = pre > -2
        out_pre.append(pre[m].copy())
        out_ray.append(ray[m].copy())
    return np.concatenate(out_pre), np.concatenate(out_ray)


def _scenes():
    return {
        "room_with_blocker": (_room_with_blocker(), 0.1),
        "emitter_blocker": (read_stage(SAMPLES / "emitter_blocker.usda"), 0.1),
        "cornell_box": (read_stage(SAMPLES / "cornell_box.usda"), 0.05),
    }


@pytest.mark.parametrize("R", [16, 128])
@pytest.mark.parametrize("name", ["room_with_blocker", "emitter_blocker", "cornell_box"])
def test_pretest_classifies_like_rays(name, R):
    scene, max_edge = _scenes()[name]
    pre, ray = _pairs(scene, max_edge, R)
    assert pre.size > 1000
    resolved = pre >= 0
    assert resolved.mean() > 0.2  # the pre-test does decide most pairs at R = 128
    assert np.array_equal(pre[resolved], ray[resolved]), (
        f"{np.sum(pre[resolved] != ray[resolved])} of {resolved.sum()} pairs differ")
    # both answers occur: the scenes have shadows
    assert (pre == 0).any() and (pre == 1).any()


@pytest.mark.parametrize("R", [8, 16, 32])
@pytest.mark.parametrize("axis", [0, 1])
def test_pretest_at_the_border_of_a_hemicube_face(R, axis):
    """Receivers seen exactly along the edge between the top face and a side
    face, behind a blocker that lies on the side face's side and only touches
    that edge: the pre-test must never call them visible where the ray is
    blocked (nor invisible where it is not).  A blocker touching a face's
    border from outside was once left out of the border pixels."""
    frame = hemicube_frame(0.0, 0.0, 1.0)
    side = frame[axis]  # the top face's right (axis 0) or up (axis 1) direction
    other = frame[1 - axis]
    # blocker: a quad in z = 1 on the far side of the line c + side + s other
    # (the 45 degree edge), touching it; a floor at z = 3 behind everything
    quad = [side * 1.0 + other * -0.6, side * 1.6 + other * -0.6, side * 1.6 + other * 0.6, side * 1.0 + other * 0.6]
    P = np.array([q + np.array([0, 0, 1.0]) for q in quad] + [[-5, -5, 3.0], [5, -5, 3.0], [5, 5, 3.0], [-5, 5, 3.0]])
    T = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    tris = _Tris(P, T)
    faces = np.array([0, 0, 1, 1], np.int32)
    ids, tri, _, cz, cf = hemicube_item_buffer(np.zeros(3), np.array([0, 0, 1.0]), R, 0.5e-9, tris, faces)
    tri_data = pack_triangles(tris.v0, tris.e1, tris.e2)
    frames = frame[None]
    s = np.linspace(-0.9, 0.9, 37)
    targets = [3.0 * (side + x * other + np.array([0, 0, 1.0])) for x in s]  # on the floor, along the edge
    vf_start = np.zeros(1, np.int64)
    vf_stop = np.ones(1, np.int64)
    vf_faces = np.array([1], np.int32)
    blocked_seen = 0
    for p in targets:
        d = p.astype(float)
        m = 1e-9 / np.linalg.norm(d)
        ts = [ray_triangle_packed(0.0, 0.0, 0.0, *d, tri_data, k) for k in range(4)]
        blocked = any(m < t < 1 - m for t in ts)
        got = classify_vertex(0, ids, tri, cz, cf, frames, 0.0, 0.0, 0.0, *d, m, 1 - m, R,
                              vf_start, vf_stop, vf_faces, 0, -1, HEMICUBE_INVISIBLE_RADIUS, tri_data)
        if blocked:
            blocked_seen += 1
            assert got != HC_VISIBLE, p
        else:
            assert got != HC_INVISIBLE, p
    assert blocked_seen > 10  # the blocker's edge does cover receivers


@pytest.mark.slow
def test_thesis_room_modes_agree_shot_by_shot(monkeypatch):
    """The first shots of the thesis room (issue 3's scene: lights, then wall
    and furniture patches as shooters) give bit-identical radiosity with and
    without the pre-test, and the pre-test decides most pairs."""
    from radiosity_usd.scenes import rooms

    # every shot cast anew: a recorded shot (solver.ShotRows) sees from other points
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", 0)

    scene = read_stage(SAMPLES / "thesis_room.usda")
    base = dict(max_edge=rooms.THESIS_ROOM_MAX_EDGE, max_shots=12)
    ref = solve(scene, Settings(visibility="rays", **base))
    hyb = solve(scene, Settings(visibility="hemicube+rays", **base))
    assert np.array_equal(hyb.radiosity, ref.radiosity)
    s = hyb.stats
    decided = s["pretest_visible"] + s["pretest_invisible"]
    assert decided > 0.85 * (decided + s["pretest_ambiguous"])


def test_thesis_single_pixel_rule_is_resolution_dependent():
    """The thesis' "own id in the pixel -> visible" misclassifies pairs at the
    blocker's shadow edge; the 9-pixel rule used by default does not."""
    scene, max_edge = _scenes()["cornell_box"]
    pre, ray = _pairs(scene, max_edge, 16, vis_radius=0)
    assert np.sum((pre == 1) & (ray == 0)) > 0


def _max_rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("R", [16, 64])
def test_modes_give_identical_radiosity(R, monkeypatch):
    # every shot cast anew: a recorded shot (solver.ShotRows) sees from other points
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", 0)
    scene = _room_with_blocker()
    base = dict(max_edge=0.12, tolerance=1e-3)
    ref = solve(scene, Settings(visibility="rays", **base))
    hyb = solve(scene, Settings(visibility="hemicube+rays", hemicube_resolution=R, **base))
    auto = solve(scene, Settings(visibility="auto", hemicube_resolution=R, **base))
    assert _max_rel(hyb.radiosity, ref.radiosity) <= 1e-12
    assert _max_rel(auto.radiosity, ref.radiosity) <= 1e-12
    assert hyb.stats["shots"] == ref.stats["shots"]
    assert hyb.stats["rays"] < ref.stats["rays"]
    assert hyb.stats["pretest_visible"] + hyb.stats["pretest_invisible"] > 0


def test_modes_agree_with_recorded_shots_in_the_default_configuration():
    """Recorded shots on (the default): a patch that shot before repeats its rows in every
    visibility mode, and the shots that are cast (lights, first shots) classify the same
    pairs visible, so the three modes give the same radiosity."""
    scene = _room_with_blocker()
    base = dict(max_edge=0.12, tolerance=1e-3)
    ref = solve(scene, Settings(visibility="rays", **base))
    assert ref.stats["repeated_shots"] > 0  # the recordings are in use
    for mode in ("hemicube+rays", "auto"):
        got = solve(scene, Settings(visibility=mode, **base))
        assert got.stats["repeated_shots"] == ref.stats["repeated_shots"]
        assert _max_rel(got.radiosity, ref.radiosity) <= 1e-12, mode
    hyb = solve(scene, Settings(visibility="hemicube+rays", **base))
    assert hyb.stats["hemicube_shots"] > 0  # the pre-test did run on the cast shots


def test_auto_picks_what_the_cost_model_predicts():
    # few pairs: the hemicube set-up is not worth it (thesis Fig. 4.1, 796 vertices)
    r, h = visibility_cost(800, 4, 200, 128, 0.2)
    assert r < h
    # many pairs: it is
    r, h = visibility_cost(4 * 100_000, 4, 1000, 128, 0.2)
    assert h < r
    # nothing saved when every pair stays ambiguous
    r, h = visibility_cost(10**6, 1, 10, 8, 1.0)
    assert h > r
    # a tiny scene: auto never renders a hemicube and equals rays
    scene = _room_with_blocker()
    base = dict(max_edge=0.3, tolerance=1e-2)
    auto = solve(scene, Settings(visibility="auto", hemicube_resolution=1024, **base))
    ref = solve(scene, Settings(**base))
    assert auto.stats["hemicube_shots"] == 0
    assert np.array_equal(auto.radiosity, ref.radiosity)


def test_settings_and_cli_flags():
    with pytest.raises(SolverError, match="visibility"):
        Settings(visibility="raster").resolved(_room_with_blocker())
    with pytest.raises(SolverError, match="hemicube_resolution"):
        Settings(visibility="auto", hemicube_resolution=15).resolved(_room_with_blocker())
    assert Settings().visibility == "rays"
    args = build_parser().parse_args(["bake", "in.usda", "-o", "out.usda", "--visibility", "hemicube+rays",
                                      "--hemicube-resolution", "64"])
    assert args.visibility == "hemicube+rays" and args.hemicube_resolution == 64
    # not given on the command line: the stage's RadiositySettings, else the default, decide
    assert build_parser().parse_args(["bake", "in.usda", "-o", "o.usda"]).visibility is None
    from radiosity_usd.io.usd_settings import resolve_settings

    assert resolve_settings({}, {"visibility": None})["visibility"] == "rays"


def test_room_samples_mesh_to_the_stated_sizes():
    from radiosity_usd.scenes import rooms

    thesis = read_stage(SAMPLES / "thesis_room.usda")
    assert thesis.n_faces == 97
    assert 4000 <= build_receiver_mesh(thesis, rooms.THESIS_ROOM_MAX_EDGE).n_vertices <= 4700
    assert math.isclose(rooms.FURNITURE_ROOM_MAX_EDGE, 0.17)


def test_room_files_match_their_builders(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_rooms", SAMPLES / "build_rooms.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    for path in build.build(tmp_path):
        assert path.read_bytes() == (SAMPLES / path.name).read_bytes(), path.name
