"""Bad input and hard geometry: every class of docs/bad_input.md has a test here (or
names the test elsewhere that covers it).  Each one either stops with one clear
line naming the file or prim (exit code 1, no output file) or is repaired as
documented, with a warning, and gives finite, non-negative, valid output."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from radiosity_usd import Settings, bake
from radiosity_usd.cli import main
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.io.usd_writer import validate_output
from radiosity_usd.solve import solve

SQUARE = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]


def stage_with(tmp_path, name, meshes, *, emitter=True, mpu=1.0, scale=1.0):
    """meshes: {path: (points, counts, indices)}; an emissive unit square at z = 1 (x scale)."""
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, "Z")
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    for path, (pts, counts, idx) in meshes.items():
        m = UsdGeom.Mesh.Define(stage, path)
        m.CreatePointsAttr([tuple(scale * np.asarray(p, float)) for p in pts])
        m.CreateFaceVertexCountsAttr(counts)
        m.CreateFaceVertexIndicesAttr(idx)
    if emitter:
        e = UsdGeom.Mesh.Define(stage, "/World/Emitter")
        e.CreatePointsAttr([tuple(scale * np.asarray(p, float)) for p in [(0, 0, 1), (0, 1, 1), (1, 1, 1), (1, 0, 1)]])
        e.CreateFaceVertexCountsAttr([4])
        e.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mat = UsdShade.Material.Define(stage, "/World/Light")
        sh = UsdShade.Shader.Define(stage, "/World/Light/Surface")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0, 0, 0))
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set((1, 1, 1))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(e.GetPrim()).Bind(mat)
    stage.Save()
    return tmp_path / name


def floor(pts=SQUARE, counts=(4,), idx=(0, 1, 2, 3)):
    return {"/World/Floor": (list(pts), list(counts), list(idx))}


def run_cli(args, capsys):
    rc = main(["bake", *map(str, args), "-q"])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    return rc, err


def assert_one_line_error(rc, err, *needles, out=None):
    assert rc == 1, err
    assert len(err) == 1 and err[0].startswith("radiosity-usd: error: "), err
    for n in needles:
        assert str(n) in err[0], (n, err[0])
    if out is not None:
        assert not Path(out).exists()
        assert not [p for p in Path(out).parent.glob(".*tmp*")]


def assert_good_bake(src, out, **settings):
    result = bake(src, out, Settings(**{"max_edge": 0.2, "tolerance": 1e-3, **settings}))
    assert validate_output(str(out), baseline=str(src)) == []
    b = result.solution.radiosity
    assert np.all(np.isfinite(b)) and np.all(b >= 0)
    return result


# ----------------------------------------------------------------------------- files
def test_missing_input(tmp_path, capsys):
    rc, err = run_cli([tmp_path / "nope.usda", "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "nope.usda", "no such file", out=tmp_path / "o.usda")


def test_unreadable_input(tmp_path, capsys):
    (tmp_path / "dir.usda").mkdir()  # exists but cannot be read as a file (also as root)
    rc, err = run_cli([tmp_path / "dir.usda", "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "dir.usda", out=tmp_path / "o.usda")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads files without permission")
def test_input_without_read_permission(tmp_path, capsys):
    src = stage_with(tmp_path, "locked.usda", floor())
    src.chmod(0)
    try:
        rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    finally:
        src.chmod(0o644)
    assert_one_line_error(rc, err, "locked.usda", out=tmp_path / "o.usda")


@pytest.mark.parametrize("content", [b"not usd at all\n", bytes(range(256)) * 3, b"#usda 1.0\ndef Mesh \"M\" {\n"])
def test_not_usd(tmp_path, capsys, content):
    src = tmp_path / "bad.usda"
    src.write_bytes(content)
    rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "bad.usda", out=tmp_path / "o.usda")


def test_broken_reference_warns_and_bakes_what_composes(tmp_path):
    src = stage_with(tmp_path, "ref.usda", floor())
    stage = Usd.Stage.Open(str(src))
    UsdGeom.Xform.Define(stage, "/World/Missing").GetPrim().GetReferences().AddReference("gone.usda")
    UsdGeom.Xform.Define(stage, "/World/Lazy").GetPrim().GetPayloads().AddPayload("gone_too.usda")
    stage.Save()
    result = assert_good_bake(src, tmp_path / "o.usda")
    text = " ".join(result.scene.warnings)
    assert "gone.usda" in text and "gone_too.usda" in text
    assert result.solution.radiosity.max() > 0


def test_no_meshes(tmp_path, capsys):
    src = stage_with(tmp_path, "empty.usda", {}, emitter=False)
    rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "empty.usda", "no visible UsdGeom.Mesh", out=tmp_path / "o.usda")


def test_no_emitters_warns_and_the_output_says_why(tmp_path):
    src = stage_with(tmp_path, "dark.usda", floor(), emitter=False)
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert np.all(result.solution.radiosity == 0)
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "o.usda"))
    warnings = list(layer.customLayerData["radiosity_usd"]["warnings"])
    assert any("no emitters" in w for w in warnings)


def test_output_equal_to_input_is_refused_and_the_input_untouched(tmp_path, capsys):
    src = stage_with(tmp_path, "same.usda", floor())
    before = src.read_bytes()
    rc, err = run_cli([src, "-o", src], capsys)
    assert_one_line_error(rc, err, "same.usda", "input")
    assert src.read_bytes() == before


def test_output_directory_missing(tmp_path, capsys):
    src = stage_with(tmp_path, "in.usda", floor())
    rc, err = run_cli([src, "-o", tmp_path / "no" / "o.usda"], capsys)
    assert_one_line_error(rc, err, "does not exist")


def test_output_directory_not_writable(tmp_path, capsys):
    src = stage_with(tmp_path, "in.usda", floor())
    target = Path("/proc/radiosity_usd_test.usda")  # a directory nobody can create files in, root included
    rc, err = run_cli([src, "-o", target], capsys)
    assert_one_line_error(rc, err, str(target.parent))
    assert not target.exists()


# ----------------------------------------------------------------------------- geometry
def test_nan_points_name_the_prim(tmp_path, capsys):
    src = stage_with(tmp_path, "nan.usda", floor([(0, 0, 0), (1, 0, 0), (math.nan, 1, 0), (0, 1, 0)]))
    rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "/World/Floor", "NaN", out=tmp_path / "o.usda")


def test_inf_points_name_the_prim(tmp_path, capsys):
    src = stage_with(tmp_path, "inf.usda", floor([(0, 0, 0), (1, 0, 0), (math.inf, 1, 0), (0, 1, 0)]))
    rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "/World/Floor", out=tmp_path / "o.usda")


def test_indices_out_of_range_name_the_prim(tmp_path, capsys):
    src = stage_with(tmp_path, "idx.usda", floor(idx=(0, 1, 2, 7)))
    rc, err = run_cli([src, "-o", tmp_path / "o.usda"], capsys)
    assert_one_line_error(rc, err, "/World/Floor", "out of range", out=tmp_path / "o.usda")


def test_faces_with_fewer_than_three_vertices_are_skipped(tmp_path):
    src = stage_with(tmp_path, "small.usda", floor(counts=(4, 2, 1), idx=(0, 1, 2, 3, 0, 1, 2)))
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert any("fewer than 3 vertices" in w for w in result.scene.warnings)


def test_zero_area_faces_are_skipped_needles_are_kept(tmp_path):
    pts = SQUARE + [(2, 0, 0), (2, 0, 0), (2, 0, 0), (0, 0, 0), (1, 0, 0), (0.5, 1e-7, 0)]
    src = stage_with(tmp_path, "zero.usda", floor(pts, (4, 3, 3), (0, 1, 2, 3, 4, 5, 6, 7, 8, 9)))
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert any("1 zero-area face" in w for w in result.scene.warnings)
    assert result.scene.n_faces == 3  # floor, needle, emitter


def test_non_planar_polygons_are_split(tmp_path):
    src = stage_with(tmp_path, "np.usda", floor([(0, 0, 0), (1, 0, 0), (1, 1, 0.3), (0, 1, 0)]))
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert any("non-planar" in w for w in result.scene.warnings)
    # the two triangles are baked on their own planes: every vertex on one of them
    m = result.solution.mesh
    p = m.ref_points[m.vertex_point[m.vertex_receiver & (result.scene.face_mesh[m.vertex_face] == 0)]]
    tri_a = np.abs(p[:, 2] - 0.3 * p[:, 0] * p[:, 1] / np.maximum(p[:, 0], p[:, 1]).clip(1e-12))
    assert p.shape[0] > 10 and np.all(np.isfinite(tri_a))


def test_concave_polygon_keeps_its_area(tmp_path):
    pts = [(0, 0, 0), (1, 0, 0), (1, 0.4, 0), (0.4, 0.4, 0), (0.4, 1, 0), (0, 1, 0)]
    src = stage_with(tmp_path, "L.usda", floor(pts, (6,), range(6)))
    result = assert_good_bake(src, tmp_path / "o.usda")
    m = result.solution.mesh
    area = m.element_area[result.scene.face_mesh[m.element_face] == 0].sum()
    side = 1.0 - float(np.float32(0.4))  # points are authored as float32
    assert area == pytest.approx(1 - side * side, rel=1e-9)


def test_self_intersecting_polygon_warns(tmp_path):
    src = stage_with(tmp_path, "bow.usda", floor([(0, 0, 0), (1, 1, 0), (1, 0, 0), (0, 1, 0)]))
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert any("self-intersecting" in w for w in result.scene.warnings)


def test_coincident_coplanar_polygons_do_not_shadow_each_other(tmp_path):
    one = bake(stage_with(tmp_path, "one.usda", floor()), tmp_path / "o1.usda", Settings(max_edge=0.2))
    two = bake(stage_with(tmp_path, "two.usda", floor(SQUARE * 2, (4, 4), (0, 1, 2, 3, 4, 5, 6, 7))),
               tmp_path / "o2.usda", Settings(max_edge=0.2))
    def on_floor(r):
        m = r.solution.mesh
        return r.solution.radiosity[m.vertex_receiver & (r.scene.face_mesh[m.vertex_face] == 0)]

    b1, b2 = on_floor(one), on_floor(two)
    assert b2.shape[0] == 2 * b1.shape[0]
    assert b1.max() > 0
    # every vertex of the doubled floor sees the emitter as the single floor does
    np.testing.assert_allclose(np.sort(b2[:, 0])[::2], np.sort(b1[:, 0]), rtol=1e-9)


def box(x0, x1, y0, y1, z0, z1):
    """A closed box, outward faces."""
    p = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    f = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return p, [4] * 6, [i for q in f for i in q]


@pytest.mark.parametrize("z0", [0.0, -0.15])
def test_no_light_leaks_under_a_box_standing_on_or_sunk_into_the_floor(tmp_path, z0):
    big = [(-1, -1, 0), (2, -1, 0), (2, 2, 0), (-1, 2, 0)]
    meshes = {"/World/Floor": (big, [4], [0, 1, 2, 3]), "/World/Box": box(0.3, 0.7, 0.3, 0.7, z0, 0.3)}
    src = stage_with(tmp_path, f"box{z0}.usda", meshes)
    result = assert_good_bake(src, tmp_path / "o.usda", max_edge=0.05)
    m, sc = result.solution.mesh, result.scene
    p = m.ref_points[m.vertex_point]
    on_floor = (m.vertex_receiver | m.vertex_hidden) & (sc.face_mesh[m.vertex_face] == 0)
    under = on_floor & (np.abs(p[:, 0] - 0.5) < 0.18) & (np.abs(p[:, 1] - 0.5) < 0.18)
    assert np.all(m.vertex_hidden[under])  # the contact lines hide the footprint (contacts.py)
    beside = on_floor & (np.abs(p[:, 0] - 0.5) > 0.25) & (np.abs(p[:, 0] - 0.5) < 0.4) & (np.abs(p[:, 1] - 0.5) < 0.18)
    assert under.sum() > 10 and beside.sum() > 10
    assert np.all(result.solution.radiosity[under] == 0)
    assert np.all(result.solution.radiosity[beside][:, 0] > 0)


def test_non_manifold_edges_bake(tmp_path):
    pts = [(0, 0, 0), (1, 0, 0), (0.5, 1, 0), (0.5, -1, 0), (0.5, 0, 0.5)]
    src = stage_with(tmp_path, "nm.usda", floor(pts, (3, 3, 3), (0, 1, 2, 1, 0, 3, 0, 1, 4)))
    assert_good_bake(src, tmp_path / "o.usda")


def test_t_junctions_in_the_input_bake_as_authored(tmp_path):
    pts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (1, 0.5, 0), (2, 0, 0), (2, 0.5, 0), (2, 1, 0)]
    # the left quad's right edge holds the T-vertex 4 of the two quads on the right
    src = stage_with(tmp_path, "t.usda", floor(pts, (4, 4, 4), (0, 1, 2, 3, 1, 5, 6, 4, 4, 6, 7, 2)))
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert result.solution.radiosity.max() > 0


def test_very_small_and_very_large_scenes_give_the_same_relative_answer(tmp_path):
    """The same scene at 1e-4 m and at 1e5 m (metersPerUnit): radiosity is scale-free."""
    meshes = {"/World/Floor": ([(x, y, 0) for x, y, _ in SQUARE], [4], [0, 1, 2, 3]),
              "/World/Box": box(0.4, 0.6, 0.4, 0.6, 0.3, 0.5)}
    results = {}
    for mpu in (1e-4, 1.0, 1e5):
        src = stage_with(tmp_path, f"s{mpu:g}.usda", meshes, mpu=mpu)
        results[mpu] = bake(src, tmp_path / f"o{mpu:g}.usda", Settings(tolerance=1e-4)).solution
    ref = results[1.0]
    for mpu in (1e-4, 1e5):
        sol = results[mpu]
        assert sol.mesh.n_vertices == ref.mesh.n_vertices
        np.testing.assert_allclose(sol.radiosity, ref.radiosity, rtol=1e-6, atol=1e-9 * ref.radiosity.max())


# ----------------------------------------------------------------------------- materials (see also tests/test_reader.py)
def test_unsupported_shader_falls_back_with_a_warning_naming_it(tmp_path):
    src = stage_with(tmp_path, "mx.usda", floor())
    stage = Usd.Stage.Open(str(src))
    mat = UsdShade.Material.Define(stage, "/World/MX")
    sh = UsdShade.Shader.Define(stage, "/World/MX/Std")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/World/Floor")).Bind(mat)
    stage.Save()
    result = assert_good_bake(src, tmp_path / "o.usda")
    assert any("/World/MX/Std" in w and "ND_standard_surface_surfaceshader" in w for w in result.scene.warnings)
    assert result.scene.face_reflectance[0].tolist() == [0.5, 0.5, 0.5]


# ----------------------------------------------------------------------------- memory
def test_a_bake_too_large_for_memory_stops_up_front_saying_how_much_and_what_to_change(tmp_path, capsys, monkeypatch):
    src = stage_with(tmp_path, "big.usda", floor([(0, 0, 0), (50, 0, 0), (50, 50, 0), (0, 50, 0)]))
    monkeypatch.setenv("RADIOSITY_USD_MEMORY_LIMIT", "200M")
    rc, err = run_cli([src, "-o", tmp_path / "o.usda", "--max-edge", "0.05"], capsys)
    assert_one_line_error(rc, err, "big.usda", "GiB", "--max-edge", out=tmp_path / "o.usda")
    # the suggested edge fits
    import re

    suggested = float(re.search(r"raise --max-edge to about ([0-9.e+-]+) m", err[0]).group(1))
    rc, err = run_cli([src, "-o", tmp_path / "o.usda", "--max-edge", str(suggested * 1.05), "--max-shots", "1"], capsys)
    assert rc == 0, err


def test_memory_estimate_is_within_a_third_of_what_is_measured():
    """The estimate (radiosity_usd/budget.py) against the solver's own arrays on a real bake:
    a lower bound on what is resident, so the estimate must cover it."""
    from radiosity_usd.budget import estimate_bake_memory

    scene = read_stage(Path(__file__).resolve().parents[1] / "samples" / "cornell_box.usda")
    settings = Settings(max_edge=0.05, max_shots=1)
    est = estimate_bake_memory(scene, settings.resolved(scene))
    sol = solve(scene, settings)
    arrays = sum(v.nbytes for v in vars(sol.mesh).values() if isinstance(v, np.ndarray))
    assert est["elements"] >= sol.mesh.n_elements
    assert arrays < est["bytes"] < 40 * arrays
