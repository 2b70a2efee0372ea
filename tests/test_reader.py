"""USD stage -> Scene (radiosity_usd.io.usd_reader.read_stage).

Small stages are built with pxr in ``tmp_path``; expected values are worked out
by hand from the authored numbers.  The last part reads every entry file of the
shared USD corpus (skipped when the corpus folder is absent).
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from radiosity_usd.io.color import blackbody_rgb
from radiosity_usd.errors import SceneError
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.scene import DEFAULT_REFLECTANCE, FACE_KIND_LIGHT, FACE_KIND_SURFACE

SQUARE = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]  # counter-clockwise seen from +Z


# ---------------------------------------------------------------- builders
def new_stage(tmp_path: Path, name: str = "scene.usda", mpu: float = 1.0, up=UsdGeom.Tokens.z):
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    return stage, path


def define_mesh(stage, path, points=SQUARE, counts=None, indices=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr(counts if counts is not None else [len(points)])
    mesh.CreateFaceVertexIndicesAttr(indices if indices is not None else list(range(len(points))))
    return mesh


def strip(n: int = 3):
    """n unit quads side by side along +x (points, counts, indices)."""
    pts = [(x, y, 0) for x in range(n + 1) for y in (0, 1)]
    idx = []
    for i in range(n):
        idx += [2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1]
    return pts, [4] * n, idx


def preview_material(stage, path, diffuse=None, emissive=None):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    if diffuse is not None:
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive is not None:
        shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat, shader


def bind(prim_or_schema, material, purpose=None):
    prim = prim_or_schema.GetPrim() if hasattr(prim_or_schema, "GetPrim") else prim_or_schema
    api = UsdShade.MaterialBindingAPI.Apply(prim)
    if purpose is None:
        api.Bind(material)
    else:
        api.Bind(material, materialPurpose=purpose)


def translate(xformable, v):
    UsdGeom.XformCommonAPI(xformable).SetTranslate(Gf.Vec3d(*v))


def normals_of_faces(scene) -> np.ndarray:
    """Right-hand normal of each face from its first three vertices (test faces are convex)."""
    p = scene.points
    v = scene.face_vertices
    o = scene.face_offsets[:-1]
    a, b, c = p[v[o]], p[v[o + 1]], p[v[o + 2]]
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def normals_of_triangles(scene) -> np.ndarray:
    p = scene.points
    t = scene.triangles
    n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def triangle_area_sum(scene, triangles=None) -> float:
    p = scene.points
    t = scene.triangles if triangles is None else triangles
    return 0.5 * float(np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1).sum())


def mesh_paths(scene) -> list[str]:
    return [m.prim_path for m in scene.meshes]


# ---------------------------------------------------------------- opening
def test_missing_file_raises_scene_error_naming_it(tmp_path):
    missing = tmp_path / "nope.usda"
    with pytest.raises(SceneError) as exc:
        read_stage(missing)
    msg = str(exc.value)
    assert str(missing) in msg and "\n" not in msg


@pytest.mark.parametrize(
    "name,content",
    [
        ("garbage.usda", "hello world\n"),
        ("notes.txt", "not usd"),
        ("cut.usda", '#usda 1.0\ndef Mesh "A" {\n int[] x = [1,\n'),
    ],
)
def test_unreadable_file_raises_one_line_scene_error(tmp_path, name, content):
    bad = tmp_path / name
    bad.write_text(content)
    with pytest.raises(SceneError) as exc:
        read_stage(bad)
    msg = str(exc.value)
    assert str(bad) in msg and "\n" not in msg


def test_directory_is_not_a_stage(tmp_path):
    with pytest.raises(SceneError, match="not a regular file"):
        read_stage(tmp_path)


def test_open_stage_and_path_give_the_same_scene(tmp_path):
    stage, path = new_stage(tmp_path)
    define_mesh(stage, "/M")
    stage.Save()
    a = read_stage(stage)
    b = read_stage(str(path))
    np.testing.assert_array_equal(a.points, b.points)
    assert a.root_layer == b.root_layer == stage.GetRootLayer().identifier


# ---------------------------------------------------------------- geometry basics
def test_plain_mesh_arrays_and_mesh_info(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/World/M")
    translate(mesh, (1, 2, 3))
    scene = read_stage(stage)
    scene.validate()
    np.testing.assert_allclose(scene.points, np.array(SQUARE) + [1, 2, 3])
    np.testing.assert_allclose(scene.local_points, SQUARE)
    np.testing.assert_array_equal(scene.face_offsets, [0, 4])
    np.testing.assert_array_equal(scene.face_vertices, [0, 1, 2, 3])
    np.testing.assert_array_equal(scene.face_kind, [FACE_KIND_SURFACE])
    np.testing.assert_array_equal(scene.face_mesh, [0])
    np.testing.assert_array_equal(scene.face_light, [-1])
    np.testing.assert_array_equal(scene.face_source_index, [0])
    np.testing.assert_allclose(scene.face_reflectance, [DEFAULT_REFLECTANCE])
    np.testing.assert_allclose(scene.face_emission, [[0, 0, 0]])
    np.testing.assert_array_equal(scene.face_double_sided, [False])
    assert scene.triangles.shape == (2, 3)
    np.testing.assert_array_equal(scene.triangle_face, [0, 0])
    assert triangle_area_sum(scene) == pytest.approx(1.0)
    (info,) = scene.meshes
    assert info.prim_path == "/World/M" and info.instance_roots == ()
    assert (info.point_start, info.point_stop, info.face_start, info.face_stop) == (0, 4, 0, 1)
    np.testing.assert_allclose(info.world_from_local[3, :3], [1, 2, 3])
    assert info.flip_winding is False and info.double_sided is False
    assert info.subdivision_scheme == "catmullClark"  # the schema fallback
    assert scene.time_code is None and scene.meters_per_unit == 1.0 and scene.up_axis == "Z"
    assert scene.warnings == []


def test_double_sided_and_subdivision_scheme_are_recorded(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/M")
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    scene = read_stage(stage)
    assert scene.meshes[0].double_sided and scene.meshes[0].subdivision_scheme == "none"
    np.testing.assert_array_equal(scene.face_double_sided, [True])


def test_meters_per_unit_scales_world_points_only(tmp_path):
    stage, _ = new_stage(tmp_path, mpu=0.01, up=UsdGeom.Tokens.y)
    mesh = define_mesh(stage, "/M", points=[(0, 0, 0), (100, 0, 0), (100, 100, 0), (0, 100, 0)])
    translate(mesh, (0, 0, 300))
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.points, [[0, 0, 3], [1, 0, 3], [1, 1, 3], [0, 1, 3]])
    np.testing.assert_allclose(scene.local_points, [[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0]])
    np.testing.assert_allclose(scene.meshes[0].world_from_local[3, :3], [0, 0, 300])  # stage units
    assert scene.meters_per_unit == 0.01
    assert scene.up_axis == "Y"  # recorded, nothing rotated (points above keep z as z)


def test_nested_rotation_and_scale(tmp_path):
    stage, _ = new_stage(tmp_path)
    parent = UsdGeom.Xform.Define(stage, "/P")
    UsdGeom.XformCommonAPI(parent).SetRotate(Gf.Vec3f(0, 0, 90))
    mesh = define_mesh(stage, "/P/M", points=[(1, 0, 0), (2, 0, 0), (2, 1, 0)])
    UsdGeom.XformCommonAPI(mesh).SetScale(Gf.Vec3f(2, 2, 2))
    scene = read_stage(stage)
    # scale 2 then rotate +90 deg about z: (x, y) -> (-2y, 2x)
    np.testing.assert_allclose(scene.points, [[0, 2, 0], [0, 4, 0], [-2, 4, 0]], atol=1e-12)


# ---------------------------------------------------------------- composition
def _asset_layer(tmp_path, name="asset.usda"):
    stage, path = new_stage(tmp_path, name)
    root = UsdGeom.Xform.Define(stage, "/Asset")
    stage.SetDefaultPrim(root.GetPrim())
    define_mesh(stage, "/Asset/Geo", points=[(0, 0, 0), (2, 0, 0), (0, 2, 0)])
    stage.Save()
    return path


def test_referenced_mesh(tmp_path):
    asset = _asset_layer(tmp_path)
    stage, path = new_stage(tmp_path)
    ref = UsdGeom.Xform.Define(stage, "/World/Ref")
    ref.GetPrim().GetReferences().AddReference(asset.name)
    translate(ref, (10, 0, 0))
    stage.Save()
    scene = read_stage(path)
    assert mesh_paths(scene) == ["/World/Ref/Geo"]
    np.testing.assert_allclose(scene.points, [[10, 0, 0], [12, 0, 0], [10, 2, 0]])


def test_payloaded_mesh_is_loaded(tmp_path):
    asset = _asset_layer(tmp_path)
    stage, path = new_stage(tmp_path)
    p = UsdGeom.Xform.Define(stage, "/World/Pay")
    p.GetPrim().GetPayloads().AddPayload(asset.name)
    translate(p, (0, 5, 0))
    stage.Save()
    scene = read_stage(path)
    assert mesh_paths(scene) == ["/World/Pay/Geo"]
    np.testing.assert_allclose(scene.points[:, 1], [5, 5, 7])


def test_mesh_in_the_selected_variant(tmp_path):
    stage, path = new_stage(tmp_path)
    prim = UsdGeom.Xform.Define(stage, "/Thing").GetPrim()
    vset = prim.GetVariantSets().AddVariantSet("shape")
    for name, pts in (("tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)]), ("quad", SQUARE)):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            define_mesh(stage, f"/Thing/{name.capitalize()}", points=pts)
    vset.SetVariantSelection("quad")
    stage.Save()
    scene = read_stage(path)
    assert mesh_paths(scene) == ["/Thing/Quad"]
    vset.SetVariantSelection("tri")
    assert mesh_paths(read_stage(stage)) == ["/Thing/Tri"]


def test_native_instances_give_one_mesh_per_occurrence(tmp_path):
    stage, _ = new_stage(tmp_path)
    stage.CreateClassPrim("/Proto")
    define_mesh(stage, "/Proto/Geo")
    for name, x in (("A", 0.0), ("B", 10.0)):
        inst = UsdGeom.Xform.Define(stage, f"/World/{name}")
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
        translate(inst, (x, 0, 0))
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/World/A/Geo", "/World/B/Geo"]
    assert [m.instance_roots for m in scene.meshes] == [("/World/A",), ("/World/B",)]
    a, b = scene.meshes
    np.testing.assert_allclose(scene.points[b.point_start : b.point_stop] - scene.points[a.point_start : a.point_stop], [[10, 0, 0]] * 4)
    np.testing.assert_allclose(scene.local_points[a.point_start : a.point_stop], scene.local_points[b.point_start : b.point_stop])


def test_nested_instances_list_roots_outermost_first(tmp_path):
    stage, _ = new_stage(tmp_path)
    stage.CreateClassPrim("/Proto")
    define_mesh(stage, "/Proto/Geo")
    stage.CreateClassPrim("/Group")
    inner = stage.DefinePrim("/Group/Inner", "Xform")
    inner.GetReferences().AddInternalReference("/Proto")
    inner.SetInstanceable(True)
    outer = stage.DefinePrim("/Outer", "Xform")
    outer.GetReferences().AddInternalReference("/Group")
    outer.SetInstanceable(True)
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/Outer/Inner/Geo"]
    assert scene.meshes[0].instance_roots == ("/Outer", "/Outer/Inner")


# ---------------------------------------------------------------- visibility, purpose, PointInstancer
def test_invisible_guide_and_proxy_are_pruned(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/Visible")
    hidden = UsdGeom.Xform.Define(stage, "/Hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    define_mesh(stage, "/Hidden/Child")
    define_mesh(stage, "/InvisibleMesh").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    define_mesh(stage, "/Guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    define_mesh(stage, "/Proxy").CreatePurposeAttr(UsdGeom.Tokens.proxy)
    define_mesh(stage, "/Render").CreatePurposeAttr(UsdGeom.Tokens.render)
    guides = UsdGeom.Scope.Define(stage, "/Guides")
    guides.CreatePurposeAttr(UsdGeom.Tokens.guide)
    define_mesh(stage, "/Guides/Inherited")
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/Visible", "/Render"]


def test_visibility_read_at_the_requested_time(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/M")
    vis = mesh.CreateVisibilityAttr()
    vis.Set(UsdGeom.Tokens.inherited, 0)
    vis.Set(UsdGeom.Tokens.invisible, 10)
    assert mesh_paths(read_stage(stage, time=0)) == ["/M"]
    assert mesh_paths(read_stage(stage, time=10)) == []
    assert mesh_paths(read_stage(stage)) == ["/M"]  # no default: earliest sample (visible)
    vis.Set(UsdGeom.Tokens.invisible, -5)
    assert mesh_paths(read_stage(stage)) == []  # the earliest sample is now invisible


def test_point_instancer_prototypes_are_skipped_with_one_warning(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/Plain")
    define_mesh(stage, "/Elsewhere/Proto2")  # a prototype outside the instancer, met first
    pi = UsdGeom.PointInstancer.Define(stage, "/Instancer")
    define_mesh(stage, "/Instancer/Protos/Proto1")
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/Instancer/Protos/Proto1"), Sdf.Path("/Elsewhere/Proto2")])
    pi.CreateProtoIndicesAttr([0, 1, 0])
    pi.CreatePositionsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(1, 0, 0), Gf.Vec3f(2, 0, 0)])
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/Plain"]
    pi_warnings = [w for w in scene.warnings if "PointInstancer" in w]
    assert len(pi_warnings) == 1 and "/Instancer" in pi_warnings[0]


# ---------------------------------------------------------------- winding
def test_left_handed_mesh_is_reversed(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/M").CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    scene = read_stage(stage)
    assert scene.meshes[0].flip_winding is True
    # leftHanded: the authored counter-clockwise square faces -Z
    np.testing.assert_allclose(normals_of_faces(scene), [[0, 0, -1]], atol=1e-12)
    np.testing.assert_allclose(normals_of_triangles(scene), [[0, 0, -1]] * 2, atol=1e-12)
    np.testing.assert_array_equal(scene.face_vertices, [3, 2, 1, 0])


def test_mirrored_mesh_keeps_its_front(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/M")
    UsdGeom.XformCommonAPI(mesh).SetScale(Gf.Vec3f(-1, 1, 1))
    scene = read_stage(stage)
    # the mirror in x keeps the surface facing +Z (normals map by the inverse transpose, diag(-1, 1, 1))
    assert scene.meshes[0].flip_winding is True
    np.testing.assert_allclose(normals_of_faces(scene), [[0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(normals_of_triangles(scene), [[0, 0, 1]] * 2, atol=1e-12)
    np.testing.assert_allclose(scene.points[:, 0], [0, -1, -1, 0])


def test_left_handed_and_mirrored_cancel(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/M")
    mesh.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    UsdGeom.XformCommonAPI(mesh).SetScale(Gf.Vec3f(1, 1, -1))
    scene = read_stage(stage)
    assert scene.meshes[0].flip_winding is False
    np.testing.assert_array_equal(scene.face_vertices, [0, 1, 2, 3])
    # leftHanded front is local -Z; the mirror in z sends it to +Z
    np.testing.assert_allclose(normals_of_faces(scene), [[0, 0, 1]], atol=1e-12)


# ---------------------------------------------------------------- topology
def test_concave_l_hexagon_is_triangulated_inside(tmp_path):
    stage, _ = new_stage(tmp_path)
    hexagon = [(2, 1, 0), (1, 1, 0), (1, 2, 0), (0, 2, 0), (0, 0, 0), (2, 0, 0)]  # starts next to the notch
    define_mesh(stage, "/L", points=hexagon)
    scene = read_stage(stage)
    assert scene.triangles.shape == (4, 3)
    assert triangle_area_sum(scene) == pytest.approx(3.0)
    np.testing.assert_allclose(normals_of_triangles(scene), [[0, 0, 1]] * 4, atol=1e-12)
    for t in scene.triangles:
        c = scene.points[t].mean(axis=0)
        # inside the L: in [0,2]x[0,2] but not in the notch [1,2]x[1,2]
        assert 0 < c[0] < 2 and 0 < c[1] < 2 and not (c[0] > 1 and c[1] > 1)


def test_hole_faces_are_dropped(tmp_path):
    stage, _ = new_stage(tmp_path)
    pts, counts, idx = strip(3)
    define_mesh(stage, "/M", pts, counts, idx).CreateHoleIndicesAttr([1])
    scene = read_stage(stage)
    np.testing.assert_array_equal(scene.face_source_index, [0, 2])
    assert scene.n_faces == 2 and scene.points.shape == (8, 3)  # every authored point is kept
    np.testing.assert_array_equal(scene.face_vertices, [0, 2, 3, 1, 4, 6, 7, 5])
    np.testing.assert_array_equal(scene.triangle_face, [0, 0, 1, 1])


def test_short_faces_are_skipped_with_a_warning(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/M", points=SQUARE, counts=[2, 4], indices=[0, 1, 0, 1, 2, 3])
    scene = read_stage(stage)
    np.testing.assert_array_equal(scene.face_source_index, [1])
    assert any("/M" in w and "fewer than 3" in w for w in scene.warnings)


@pytest.mark.parametrize(
    "counts,indices,points,needle",
    [
        ([4], [0, 1, 2, 7], SQUARE, "out of range"),
        ([4], [0, 1, 2], SQUARE, "faceVertexCounts"),
        ([4], [0, 1, 2, 3], [(0, 0, 0), (1, 0, 0), (1, float("nan"), 0), (0, 1, 0)], "NaN"),
    ],
)
def test_bad_topology_or_points_raise_naming_the_prim(tmp_path, counts, indices, points, needle):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/Bad/Mesh", points=points, counts=counts, indices=indices)
    with pytest.raises(SceneError) as exc:
        read_stage(stage)
    assert "/Bad/Mesh" in str(exc.value) and needle in str(exc.value) and "\n" not in str(exc.value)


def test_topology_only_in_time_samples_uses_the_earliest(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreatePointsAttr().Set([Gf.Vec3f(*p) for p in SQUARE], 1.0)
    mesh.GetPointsAttr().Set([Gf.Vec3f(2 * x, 2 * y, z) for x, y, z in SQUARE], 2.0)
    mesh.CreateFaceVertexCountsAttr().Set([4], 1.0)
    mesh.CreateFaceVertexIndicesAttr().Set([0, 1, 2, 3], 1.0)
    np.testing.assert_allclose(read_stage(stage).points, SQUARE)
    np.testing.assert_allclose(read_stage(stage, time=2.0).points, 2 * np.array(SQUARE))
    assert read_stage(stage, time=2.0).time_code == 2.0


def test_time_sampled_transform(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/M")
    op = mesh.AddTranslateOp()
    op.Set(Gf.Vec3d(5, 0, 0), 0.0)
    op.Set(Gf.Vec3d(15, 0, 0), 10.0)
    np.testing.assert_allclose(read_stage(stage).points[0], [5, 0, 0])  # no default: earliest sample
    np.testing.assert_allclose(read_stage(stage, time=5.0).points[0], [10, 0, 0])  # interpolated


def test_100k_face_mesh_reads(tmp_path):
    """Correctness on a large mesh (its speed is measured by benchmarks/reader.py)."""
    stage, _ = new_stage(tmp_path)
    n = 317  # 100,489 quads
    x, y = np.meshgrid(np.arange(n + 1, dtype=np.float32), np.arange(n + 1, dtype=np.float32))
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size, dtype=np.float32)])
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    idx = np.stack([i, i + 1, i + n + 2, i + n + 1], axis=1).ravel().astype(np.int32)
    mesh = UsdGeom.Mesh.Define(stage, "/Grid")
    from pxr import Vt

    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n * n, 4, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx))
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(Vt.Vec3fArray.FromNumpy(np.full_like(pts, 0.25)))
    scene = read_stage(stage)
    assert scene.n_faces == n * n and scene.triangles.shape == (2 * n * n, 3)
    np.testing.assert_allclose(scene.face_reflectance[::997], 0.25)


# ---------------------------------------------------------------- materials
def test_bound_preview_surface_gives_reflectance_and_emission(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, _ = preview_material(stage, "/Looks/Lamp", diffuse=(0.2, 0.4, 0.6), emissive=(1, 2, 3))
    bind(define_mesh(stage, "/M"), mat)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.2, 0.4, 0.6]], rtol=1e-6)
    np.testing.assert_allclose(scene.face_emission, [[1, 2, 3]])
    assert scene.meshes[0].material_paths == ("/Looks/Lamp",)


def test_preview_surface_defaults_when_inputs_are_unauthored(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, _ = preview_material(stage, "/Looks/Plain")
    bind(define_mesh(stage, "/M"), mat)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.18] * 3])
    np.testing.assert_allclose(scene.face_emission, [[0, 0, 0]])


def test_geom_subsets_override_per_face(tmp_path):
    stage, _ = new_stage(tmp_path)
    pts, counts, idx = strip(3)
    mesh = define_mesh(stage, "/M", pts, counts, idx)
    mesh.CreateHoleIndicesAttr([0])
    a, _ = preview_material(stage, "/Looks/A", diffuse=(0.1, 0.1, 0.1))
    b, _ = preview_material(stage, "/Looks/B", diffuse=(0.7, 0.7, 0.7), emissive=(4, 4, 4))
    bind(mesh, a)
    subset = UsdGeom.Subset.CreateGeomSubset(mesh, "glow", UsdGeom.Tokens.face, [1], familyName=UsdShade.Tokens.materialBind)
    bind(subset, b)
    scene = read_stage(stage)
    np.testing.assert_array_equal(scene.face_source_index, [1, 2])
    np.testing.assert_allclose(scene.face_reflectance, [[0.7] * 3, [0.1] * 3], rtol=1e-6)
    np.testing.assert_allclose(scene.face_emission, [[4] * 3, [0] * 3])
    assert set(scene.meshes[0].material_paths) == {"/Looks/A", "/Looks/B"}


def test_preview_purpose_binding_is_found_and_full_wins(tmp_path):
    stage, _ = new_stage(tmp_path)
    full, _ = preview_material(stage, "/Looks/Full", diffuse=(0.3, 0.3, 0.3))
    prev, _ = preview_material(stage, "/Looks/Preview", diffuse=(0.6, 0.6, 0.6))
    m1 = define_mesh(stage, "/OnlyPreview")
    bind(m1, prev, UsdShade.Tokens.preview)
    m2 = define_mesh(stage, "/Both")
    bind(m2, prev, UsdShade.Tokens.preview)
    UsdShade.MaterialBindingAPI(m2.GetPrim()).Bind(full, materialPurpose=UsdShade.Tokens.full)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.6] * 3, [0.3] * 3], rtol=1e-6)


def test_material_interface_input_connection(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, shader = preview_material(stage, "/Looks/M")
    base = mat.CreateInput("baseColor", Sdf.ValueTypeNames.Color3f)
    base.Set(Gf.Vec3f(0.25, 0.5, 0.75))
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(base)
    bind(define_mesh(stage, "/M"), mat)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.25, 0.5, 0.75]])
    assert scene.warnings == []


def _textured(stage, path, fallback=None, own=None):
    mat, shader = preview_material(stage, path)
    tex = UsdShade.Shader.Define(stage, f"{path}/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("missing.png")
    if fallback is not None:
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*fallback))
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    inp = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if own is not None:
        inp.Set(Gf.Vec3f(*own))
    inp.ConnectToSource(rgb)
    return mat


@pytest.mark.parametrize(
    "fallback,own,expected",
    [((0.3, 0.2, 0.1, 1.0), (0.9, 0.9, 0.9), (0.3, 0.2, 0.1)), (None, (0.4, 0.5, 0.6), (0.4, 0.5, 0.6)), (None, None, (0.18, 0.18, 0.18))],
)
def test_texture_connected_input_falls_back_and_warns_once(tmp_path, fallback, own, expected):
    stage, _ = new_stage(tmp_path)
    mat = _textured(stage, "/Looks/Wood", fallback, own)
    bind(define_mesh(stage, "/A"), mat)
    bind(define_mesh(stage, "/B"), mat)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [expected, expected], rtol=1e-6)
    tex_warnings = [w for w in scene.warnings if "/Looks/Wood" in w]
    assert len(tex_warnings) == 1 and "/Looks/Wood/Tex" in tex_warnings[0]


def test_primvar_reader_feeds_display_color(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, shader = preview_material(stage, "/Looks/Vc")
    reader = UsdShade.Shader.Define(stage, "/Looks/Vc/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("displayColor")
    out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float3)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(out)
    pts, counts, idx = strip(2)
    mesh = define_mesh(stage, "/M", pts, counts, idx)
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set([Gf.Vec3f(0.1, 0.2, 0.3), Gf.Vec3f(0.4, 0.5, 0.6)])
    bind(mesh, mat)
    bind(define_mesh(stage, "/NoPrimvar"), mat)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.18] * 3], rtol=1e-6)


def test_time_sampled_emission(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, shader = preview_material(stage, "/Looks/M", emissive=(0, 0, 0))
    em = shader.GetInput("emissiveColor").GetAttr()
    em.Set(Gf.Vec3f(0, 0, 0), 0.0)
    em.Set(Gf.Vec3f(8, 0, 0), 4.0)
    bind(define_mesh(stage, "/M"), mat)
    np.testing.assert_allclose(read_stage(stage).face_emission, [[0, 0, 0]])  # the default value
    np.testing.assert_allclose(read_stage(stage, time=4.0).face_emission, [[8, 0, 0]])
    np.testing.assert_allclose(read_stage(stage, time=2.0).face_emission, [[4, 0, 0]])


def test_non_preview_surface_warns_and_falls_back_to_display_color(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat = UsdShade.Material.Define(stage, "/Looks/X")
    sh = UsdShade.Shader.Define(stage, "/Looks/X/Std")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "out")
    mtlx_only = UsdShade.Material.Define(stage, "/Looks/MtlxOnly")
    sh2 = UsdShade.Shader.Define(stage, "/Looks/MtlxOnly/Std")
    sh2.CreateIdAttr("ND_standard_surface_surfaceshader")
    mtlx_only.CreateSurfaceOutput("mtlx").ConnectToSource(sh2.ConnectableAPI(), "out")
    m = define_mesh(stage, "/M")
    m.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([Gf.Vec3f(0.3, 0.3, 0.3)])
    bind(m, mat)
    bind(define_mesh(stage, "/N"), mtlx_only)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, [[0.3] * 3, DEFAULT_REFLECTANCE], rtol=1e-6)
    assert any("/Looks/X/Std" in w and "ND_standard_surface_surfaceshader" in w for w in scene.warnings)
    assert any("/Looks/MtlxOnly" in w and "mtlx" in w for w in scene.warnings)


@pytest.mark.parametrize(
    "interp,values,indices,expected",
    [
        ("constant", [(0.2, 0.3, 0.4)], None, [[0.2, 0.3, 0.4]] * 2),
        ("uniform", [(0.1, 0.1, 0.1), (0.5, 0.5, 0.5)], None, [[0.1] * 3, [0.5] * 3]),
        # points 0..5 (strip(2) order); face 0 uses 0,2,3,1, face 1 uses 2,4,5,3
        ("vertex", [(0.0,) * 3, (0.4,) * 3, (0.2,) * 3, (0.2,) * 3, (0.6,) * 3, (0.6,) * 3], None, [[0.2] * 3, [0.4] * 3]),
        ("faceVarying", [(0.1,) * 3, (0.5,) * 3], [0, 0, 0, 1, 1, 1, 1, 1], [[0.2] * 3, [0.5] * 3]),
    ],
)
def test_display_color_fallback_any_interpolation(tmp_path, interp, values, indices, expected):
    stage, _ = new_stage(tmp_path)
    pts, counts, idx = strip(2)
    mesh = define_mesh(stage, "/M", pts, counts, idx)
    pv = mesh.CreateDisplayColorPrimvar(interp)
    pv.Set([Gf.Vec3f(*v) for v in values])
    if indices is not None:
        pv.SetIndices(indices)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_reflectance, expected, rtol=1e-6)


def test_default_grey_without_material_or_display_color(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/M")
    np.testing.assert_allclose(read_stage(stage).face_reflectance, [DEFAULT_REFLECTANCE])
    assert DEFAULT_REFLECTANCE == (0.5, 0.5, 0.5)


def test_reflectance_of_one_raises_unless_clamped(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, _ = preview_material(stage, "/Looks/White", diffuse=(1.0, 0.5, 0.5))
    bind(define_mesh(stage, "/Wall"), mat)
    with pytest.raises(SceneError) as exc:
        read_stage(stage)
    msg = str(exc.value)
    assert "/Wall" in msg and "/Looks/White" in msg and "\n" not in msg
    scene = read_stage(stage, clamp_reflectance=True)
    np.testing.assert_allclose(scene.face_reflectance, [[0.999, 0.5, 0.5]])
    assert any("/Wall" in w and "clamped" in w for w in scene.warnings)


def test_negative_reflectance_raises_or_clamps_to_zero(tmp_path):
    stage, _ = new_stage(tmp_path)
    mat, _ = preview_material(stage, "/Looks/Neg", diffuse=(-0.1, 0.5, 0.5))
    bind(define_mesh(stage, "/M"), mat)
    with pytest.raises(SceneError, match="/M"):
        read_stage(stage)
    np.testing.assert_allclose(read_stage(stage, clamp_reflectance=True).face_reflectance, [[0.0, 0.5, 0.5]])


def test_display_color_white_follows_the_same_rule(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/M").CreateDisplayColorPrimvar().Set([Gf.Vec3f(1, 1, 1)])
    with pytest.raises(SceneError, match="displayColor"):
        read_stage(stage)


@pytest.mark.parametrize("emissive", [(-1.0, 0.0, 0.0), (float("nan"), 0.0, 0.0), (float("inf"), 1.0, 1.0)])
def test_bad_emission_raises(tmp_path, emissive):
    stage, _ = new_stage(tmp_path)
    mat, _ = preview_material(stage, "/Looks/Bad", emissive=emissive)
    bind(define_mesh(stage, "/M"), mat)
    with pytest.raises(SceneError) as exc:
        read_stage(stage, clamp_reflectance=True)
    assert "/M" in str(exc.value) and "/Looks/Bad" in str(exc.value)


# ---------------------------------------------------------------- lights
def rect_light(stage, path, width, height, intensity=1.0, exposure=0.0, color=(1, 1, 1), normalize=False):
    light = UsdLux.RectLight.Define(stage, path)
    light.CreateWidthAttr(width)
    light.CreateHeightAttr(height)
    light.CreateIntensityAttr(intensity)
    light.CreateExposureAttr(exposure)
    light.CreateColorAttr(Gf.Vec3f(*color))
    light.CreateNormalizeAttr(normalize)
    return light


@pytest.mark.parametrize("normalize", [False, True])
def test_rect_light_radiance_area_and_normal(tmp_path, normalize):
    stage, _ = new_stage(tmp_path, mpu=0.01)
    light = rect_light(stage, "/Lights/Key", 200, 100, intensity=3, exposure=1, color=(1, 0.5, 0.25), normalize=normalize)
    translate(light, (0, 0, 300))
    define_mesh(stage, "/Floor")
    scene = read_stage(stage)
    (li,) = scene.lights
    assert li.prim_path == "/Lights/Key" and li.light_type == "RectLight"
    f = li.face_start
    assert (li.face_start, li.face_stop) == (1, 2)
    assert scene.face_kind[f] == FACE_KIND_LIGHT and scene.face_mesh[f] == -1 and scene.face_light[f] == 0
    np.testing.assert_allclose(scene.face_reflectance[f], 0)
    area = 2.0 * 1.0  # 200 cm x 100 cm
    expected = np.array([6.0, 3.0, 1.5]) / (area if normalize else 1.0)  # 3 * 2^1 * colour
    np.testing.assert_allclose(scene.face_emission[f], expected)
    tri = scene.triangle_face == f
    assert triangle_area_sum(scene, scene.triangles[tri]) == pytest.approx(area)
    np.testing.assert_allclose(normals_of_faces(scene)[f], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(normals_of_triangles(scene)[tri], [[0, 0, -1]] * 2, atol=1e-12)
    verts = scene.face_vertices[scene.face_offsets[f] : scene.face_offsets[f + 1]]
    np.testing.assert_allclose(scene.points[verts, 2], 3.0)
    np.testing.assert_allclose(np.abs(scene.local_points[verts, :2]), [[100, 50]] * 4)
    assert scene.face_label(f) == "/Lights/Key (light)"


@pytest.mark.parametrize(
    "setup,normal",
    [
        (lambda x: x.SetRotate(Gf.Vec3f(90, 0, 0)), (0, 1, 0)),  # local -Z -> +Y
        (lambda x: x.SetScale(Gf.Vec3f(1, 1, -1)), (0, 0, 1)),  # mirror: emits toward +Z
        (lambda x: x.SetScale(Gf.Vec3f(-1, 1, 1)), (0, 0, -1)),  # mirror in x: still -Z
    ],
)
def test_rect_light_normal_follows_the_world_transform(tmp_path, setup, normal):
    stage, _ = new_stage(tmp_path)
    light = rect_light(stage, "/L", 1, 1)
    setup(UsdGeom.XformCommonAPI(light))
    scene = read_stage(stage)
    np.testing.assert_allclose(normals_of_faces(scene)[0], normal, atol=1e-12)
    np.testing.assert_allclose(normals_of_triangles(scene), [normal] * 2, atol=1e-12)


def test_normalized_light_divides_by_its_scaled_area(tmp_path):
    stage, _ = new_stage(tmp_path)
    light = rect_light(stage, "/L", 1, 1, intensity=8, normalize=True)
    UsdGeom.XformCommonAPI(light).SetScale(Gf.Vec3f(2, 2, 1))
    np.testing.assert_allclose(read_stage(stage).face_emission, [[2, 2, 2]])  # 8 / 4 m^2


@pytest.mark.parametrize("segments", [32, 7])
def test_disk_light_polygon_has_the_disk_area(tmp_path, segments):
    stage, _ = new_stage(tmp_path, mpu=0.01)
    disk = UsdLux.DiskLight.Define(stage, "/Disk")
    disk.CreateRadiusAttr(50.0)  # 0.5 m
    disk.CreateIntensityAttr(2.0)
    disk.CreateNormalizeAttr(True)
    scene = read_stage(stage, disk_light_segments=segments)
    assert scene.lights[0].light_type == "DiskLight"
    assert scene.face_offsets[-1] == segments and scene.triangles.shape == (segments - 2, 3)
    assert triangle_area_sum(scene) == pytest.approx(math.pi * 0.25, rel=1e-12)
    np.testing.assert_allclose(normals_of_triangles(scene), [[0, 0, -1]] * (segments - 2), atol=1e-12)
    np.testing.assert_allclose(scene.face_emission, [[2 / (math.pi * 0.25)] * 3])


def test_color_temperature_uses_the_blackbody(tmp_path):
    stage, _ = new_stage(tmp_path)
    light = rect_light(stage, "/L", 1, 1, intensity=2, color=(1, 0.5, 1))
    light.CreateEnableColorTemperatureAttr(True)
    light.CreateColorTemperatureAttr(4000.0)
    scene = read_stage(stage)
    np.testing.assert_allclose(scene.face_emission[0], 2 * np.array([1, 0.5, 1]) * blackbody_rgb(4000.0))
    # independent check against USD's own table (UsdLuxBlackbodyTemperatureAsRgb), also Y-normalised Rec.709
    np.testing.assert_allclose(blackbody_rgb(4000.0), list(UsdLux.BlackbodyTemperatureAsRgb(4000.0)), rtol=2e-3)


@pytest.mark.parametrize("kelvin", [2000.0, 3000.0, 5000.0, 6500.0, 10000.0])
def test_blackbody_rgb_matches_usd_and_has_unit_luminance(kelvin):
    rgb = blackbody_rgb(kelvin)
    assert rgb.shape == (3,) and rgb.dtype == np.float64
    np.testing.assert_allclose(rgb, list(UsdLux.BlackbodyTemperatureAsRgb(kelvin)), rtol=2e-3, atol=1e-3)
    assert float(rgb @ [0.2126, 0.7152, 0.0722]) == pytest.approx(1.0, rel=1e-3)  # ITU-R BT.709 luma weights


def test_blackbody_below_the_rec709_gamut_is_clipped_and_renormalised():
    rgb = blackbody_rgb(1000.0)
    assert np.all(rgb >= 0) and rgb[0] > 4 * rgb[1] > 0
    assert float(rgb @ [0.2126, 0.7152, 0.0722]) == pytest.approx(1.0, rel=1e-3)
    assert blackbody_rgb([3000.0, 6500.0]).shape == (2, 3)
    with pytest.raises(Exception):
        blackbody_rgb(-5.0)


def test_invisible_light_is_skipped(tmp_path):
    stage, _ = new_stage(tmp_path)
    rect_light(stage, "/L", 1, 1).CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    scene = read_stage(stage)
    assert scene.lights == [] and scene.n_faces == 0


def test_other_light_types_warn_once_and_are_ignored(tmp_path):
    stage, _ = new_stage(tmp_path)
    UsdLux.DistantLight.Define(stage, "/Sun")
    UsdLux.DomeLight.Define(stage, "/Dome")
    UsdLux.PortalLight.Define(stage, "/Portal")
    scene = read_stage(stage)
    assert scene.lights == [] and scene.n_faces == 0
    for path in ("/Portal", "/Sun", "/Dome"):
        assert sum(w.startswith(path + ":") and "ignored" in w for w in scene.warnings) == 1


def test_mesh_light_api_is_read_as_a_surface_with_a_warning(tmp_path):
    stage, _ = new_stage(tmp_path)
    mesh = define_mesh(stage, "/Glow")
    UsdLux.MeshLightAPI.Apply(mesh.GetPrim())
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/Glow"] and scene.lights == []
    assert any(w.startswith("/Glow:") and "MeshLightAPI" in w for w in scene.warnings)


def test_negative_light_size_uses_its_magnitude(tmp_path):
    stage, _ = new_stage(tmp_path)
    rect_light(stage, "/L", -2, 1)
    scene = read_stage(stage)
    assert triangle_area_sum(scene) == pytest.approx(2.0)
    np.testing.assert_allclose(normals_of_faces(scene), [[0, 0, -1]], atol=1e-12)
    assert any("/L" in w and "negative" in w for w in scene.warnings)


def test_legacy_light_attributes_warn(tmp_path):
    stage, _ = new_stage(tmp_path)
    prim = stage.DefinePrim("/Old", "RectLight")
    prim.CreateAttribute("intensity", Sdf.ValueTypeNames.Float).Set(50.0)
    prim.CreateAttribute("width", Sdf.ValueTypeNames.Float).Set(4.0)
    scene = read_stage(stage)
    (w,) = [w for w in scene.warnings if "pre-21.05" in w]
    assert "/Old" in w and "intensity" in w and "width" in w
    # the schema fallbacks are read instead: intensity 1, width 1, height 1
    np.testing.assert_allclose(scene.face_emission, [[1, 1, 1]])
    assert triangle_area_sum(scene) == pytest.approx(1.0)


def test_negative_light_intensity_raises(tmp_path):
    stage, _ = new_stage(tmp_path)
    rect_light(stage, "/L", 1, 1, intensity=-1)
    with pytest.raises(SceneError, match="/L"):
        read_stage(stage)


# ---------------------------------------------------------------- warnings and logging
def test_composition_errors_become_warnings(tmp_path):
    stage, _ = new_stage(tmp_path)
    define_mesh(stage, "/Good")
    stage.DefinePrim("/Broken").GetReferences().AddReference("does_not_exist.usda")
    scene = read_stage(stage)
    assert mesh_paths(scene) == ["/Good"]
    (w,) = [w for w in scene.warnings if "composition error" in w]
    assert "/Broken" in w and "\n" not in w


def test_warnings_are_logged_one_line_each(tmp_path, caplog):
    stage, _ = new_stage(tmp_path)
    UsdLux.DistantLight.Define(stage, "/Sun")
    with caplog.at_level(logging.WARNING, logger="radiosity_usd"):
        scene = read_stage(stage)
    assert scene.warnings and [r.getMessage() for r in caplog.records if r.name == "radiosity_usd"] == scene.warnings
    assert all("\n" not in w for w in scene.warnings)


def test_bad_disk_segment_count():
    from radiosity_usd.errors import RadiosityError

    with pytest.raises(RadiosityError):
        read_stage(Usd.Stage.CreateInMemory(), disk_light_segments=2)


def test_empty_stage_gives_an_empty_valid_scene():
    scene = read_stage(Usd.Stage.CreateInMemory())
    scene.validate()
    assert scene.n_faces == 0 and scene.points.shape == (0, 3) and scene.triangles.shape == (0, 3)


# ---------------------------------------------------------------- the shared corpus
CORPUS = Path(__file__).resolve().parents[2] / "shared" / "usd-corpus"
ENTRIES = (CORPUS / "_tools" / "entries.txt").read_text().split() if (CORPUS / "_tools" / "entries.txt").is_file() else []
needs_corpus = pytest.mark.skipif(not ENTRIES, reason=f"USD corpus not found at {CORPUS}")

# Expected counts where the MANIFEST pins them down (read with clamp_reflectance=True).
# meshes / faces count what is baked: PointInstancer prototypes, invisible, guide and proxy meshes excluded.
EXPECTED = {
    "mixed.usda": dict(meshes=1, faces=11, lights=0),
    "metersPerUnit_mix.usda": dict(meshes=0, faces=0, lights=0),
    "upAxis_Z.usda": dict(meshes=0, faces=0, lights=0),
    "animated_cube_translation.usda": dict(meshes=1, faces=6, lights=0),
    # 3 SphereLights, each tessellated into 128 faces (16 around, 8 rings)
    "ExternalReferenceBadTargetTest.usda": dict(meshes=2, faces=65 + 3 * 128, lights=3, ignored_lights=0),
    "vehicleVariants.usda": dict(meshes=6, faces=1988, lights=0),
    "Teapot.usd": dict(meshes=1, faces=1236, lights=0),
    "standard_shader_ball_scene.usda": dict(meshes=12, faces=7998 + 5, lights=5),
    "testUsdImagingGLFaceVarying.usda": dict(meshes=2, faces=27 - 3, lights=0),  # 3 hole faces
    "leftHanded.usda": dict(meshes=1, faces=36, lights=0),
    "torch.usda": dict(meshes=1, faces=50 + 128, lights=1, ignored_lights=0),  # its SphereLight
    "mxLights.usda": dict(meshes=0, faces=1, lights=1, ignored_lights=2),  # DiskLight read, 2 DistantLights
    # 35 mesh occurrences minus 6 invisible, 3 guide and 3 proxy ones
    "cubeSbdv_instanced.usda": dict(meshes=35 - 6 - 3 - 3, faces=6 * (35 - 6 - 3 - 3), lights=0),
    "testPreviewSurfaceAnimated.usda": dict(meshes=1, faces=1, lights=0),
    "cornell-box.usda": dict(meshes=16, faces=16, lights=0, emitting_faces=1),
    "BoxAnimated.usdz": dict(meshes=2, faces=254, lights=0),
    "cornell_box.usda": dict(meshes=8, faces=16, lights=0, emitting_faces=1),
}
# upper bounds where PointInstancers remove an amount the MANIFEST does not give
AT_MOST = {"chess_set.usda": 21, "testUsdImagingGLGeomSubsets.usda": 24 - 2, "scene.usda": 10, "pi_pi_xform.usda": 4}
POINT_INSTANCERS = {"chess_set.usda": 2}


def _check_scene_error(exc: SceneError) -> None:
    msg = str(exc)
    assert "\n" not in msg and "/" in msg, f"SceneError must be one line naming a prim: {msg!r}"


@needs_corpus
@pytest.mark.parametrize("entry", ENTRIES, ids=[e.split("/")[-1] for e in ENTRIES])
def test_corpus_entry_reads_or_fails_cleanly(entry):
    try:
        scene = read_stage(CORPUS / entry)
    except SceneError as exc:
        _check_scene_error(exc)
        return
    scene.validate()
    assert all("\n" not in w for w in scene.warnings)


@needs_corpus
@pytest.mark.parametrize("entry", ENTRIES, ids=[e.split("/")[-1] for e in ENTRIES])
def test_corpus_entry_with_clamping(entry):
    name = entry.split("/")[-1]
    scene = read_stage(CORPUS / entry, clamp_reflectance=True)
    scene.validate()
    lit = int(np.count_nonzero(scene.face_emission.max(axis=1) > 0))
    if name in EXPECTED:
        exp = EXPECTED[name]
        assert len(scene.meshes) == exp["meshes"]
        # the analyser counts every authored face; the reader skips zero-area ones with a warning
        skipped = sum(int(m.group(1)) for w in scene.warnings if (m := re.search(r": (\d+) zero-area face", w)))
        assert scene.n_faces + skipped == exp["faces"]
        assert len(scene.lights) == exp["lights"]
        if "ignored_lights" in exp:
            assert sum("is ignored (only Rect, Disk, Sphere and Cylinder" in w for w in scene.warnings) == exp["ignored_lights"]
        if "emitting_faces" in exp:
            assert lit == exp["emitting_faces"]
    if name in AT_MOST:
        assert 0 < len(scene.meshes) <= AT_MOST[name]
    if name in POINT_INSTANCERS:
        assert sum("PointInstancer" in w for w in scene.warnings) == POINT_INSTANCERS[name]


@needs_corpus
def test_corpus_cornell_box_values():
    """cornell_box.usda: mm units, measured colours (MANIFEST 'Cornell Box data' section)."""
    scene = read_stage(CORPUS / "cornell_box.usda")
    assert scene.meters_per_unit == 0.001 and scene.up_axis == "Y"
    lit = np.flatnonzero(scene.face_emission.max(axis=1) > 0)
    np.testing.assert_allclose(scene.face_emission[lit[0]], [20.7295, 10.8626, 2.7724], rtol=1e-4)
    # the published box is about 0.56 m across
    assert 0.5 < np.ptp(scene.points[:, 0]) < 0.6
    refl = {tuple(np.round(r, 3)) for r in scene.face_reflectance}
    assert (0.736, 0.737, 0.738) in refl and (0.068, 0.399, 0.086) in refl and (0.492, 0.049, 0.051) in refl


@needs_corpus
def test_corpus_cornell_box_rect_light_variant():
    stage = Usd.Stage.Open(str(CORPUS / "cornell_box.usda"), Usd.Stage.LoadAll)
    prim = next(p for p in stage.Traverse() if p.GetVariantSets().HasVariantSet("lightRepresentation"))
    prim.GetVariantSets().GetVariantSet("lightRepresentation").SetVariantSelection("rect_light")
    scene = read_stage(stage)
    assert len(scene.meshes) == 7 and len(scene.lights) == 1 and scene.lights[0].light_type == "RectLight"
    f = scene.lights[0].face_start
    # the light hangs under the ceiling and shines down (-Y in this Y-up box)
    assert normals_of_faces(scene)[f][1] == pytest.approx(-1.0, abs=1e-9)


@needs_corpus
def test_corpus_chess_set_is_left_handed_and_large():
    scene = read_stage(CORPUS / "usdwg/full_assets/OpenChessSet/chess_set.usda")
    assert scene.n_faces > 300_000
    assert all(m.subdivision_scheme == "catmullClark" for m in scene.meshes)
    assert sum(m.flip_winding for m in scene.meshes) >= 13
    assert sum(w.startswith("composition error") for w in scene.warnings) == 19


def _light_stage(tmp_path, define):
    from pxr import Gf

    stage = Usd.Stage.CreateNew(str(tmp_path / "l.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([Gf.Vec3f(-3, -3, 0), Gf.Vec3f(3, -3, 0), Gf.Vec3f(3, 3, 0), Gf.Vec3f(-3, 3, 0)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    define(stage)
    stage.GetRootLayer().Save()
    return tmp_path / "l.usda"


def test_sphere_and_cylinder_lights_become_outward_polygons_of_the_same_area(tmp_path):
    import math

    from pxr import Gf, UsdLux

    def define(stage):
        s = UsdLux.SphereLight.Define(stage, "/World/Sphere")
        s.CreateRadiusAttr(0.25)
        s.CreateIntensityAttr(3.0)
        s.AddTranslateOp().Set(Gf.Vec3d(0, 0, 2))
        c = UsdLux.CylinderLight.Define(stage, "/World/Tube")
        c.CreateRadiusAttr(0.1)
        c.CreateLengthAttr(1.2)
        c.CreateIntensityAttr(2.0)
        c.CreateNormalizeAttr(True)
        c.AddTranslateOp().Set(Gf.Vec3d(1, 0, 1))

    scene = read_stage(_light_stage(tmp_path, define))
    from radiosity_usd.geometry import newell_normal, polygon_area

    for li, (centre, area, le) in enumerate(((np.array([0, 0, 2.0]), 4 * math.pi * 0.25**2, 3.0),
                                             (None, 2 * math.pi * 0.1 * 1.2, None))):
        info = scene.lights[li]
        faces = range(info.face_start, info.face_stop)
        polys = [scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]] for f in faces]
        assert sum(polygon_area(p) for p in polys) == pytest.approx(area, rel=1e-6)  # float32 attributes
        for p in polys:
            c = p.mean(axis=0)
            axis_point = centre if centre is not None else np.array([c[0], 0.0, 1.0])
            assert np.dot(newell_normal(p), c - axis_point) > 0  # emits outward
        e = scene.face_emission[info.face_start]
        expected = le if le is not None else 2.0 / area  # normalize divides by the area
        np.testing.assert_allclose(e, expected, rtol=1e-6)
