"""Tests of radiosity_usd.io.usd_writer: the baked layer, its validity, atomic writes.

Bakes are fabricated here: every face of an input mesh is split into a fan of
triangles around a new centre point (a quad becomes 4 triangles), computed from
the authored points, with made-up colours.  Inputs are small stages written to
tmp_path and real files of the shared USD corpus.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from radiosity_usd.errors import OutputError, SceneError
from radiosity_usd.io import usd_writer
from radiosity_usd.io.usd_writer import (
    RADIANCE_PRIMVAR,
    MeshBake,
    read_custom_layer_data,
    validate_output,
    validator_names,
    write_bake,
)

CORPUS = Path(__file__).resolve().parents[2] / "shared" / "usd-corpus"
needs_corpus = pytest.mark.skipif(not CORPUS.is_dir(), reason=f"USD corpus not found at {CORPUS}")

CORNELL_MM = "cornell_box.usda"
CORNELL_PABLODE = "pablode/cornell-box/usdpreviewsurface/cornell-box.usda"
CUBES_INSTANCED = "openusd/pxr/usd/usdGeom/testenv/testUsdGeomBBoxCache/cubeSbdv_instanced.usda"
TORCH = "openusd/pxr/usd/usdLux/testenv/testUsdLuxLightListAPI/torch.usda"
GEOM_SUBSETS = "openusd/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLGeomSubsets/testUsdImagingGLGeomSubsets.usda"

SMALL_USDA = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 0.01
    upAxis = "Z"
    startTimeCode = 1
    endTimeCode = 10
    timeCodesPerSecond = 30
    framesPerSecond = 30
    kilogramsPerUnit = 0.5
)

def Xform "World" (
    kind = "assembly"
)
{
    def Mesh "Quads" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {
        point3f[] points = [(0, 0, 0), (2, 0, 0), (2, 2, 0), (0, 2, 0), (4, 0, 0), (4, 2, 0)]
        int[] faceVertexCounts = [4, 4]
        int[] faceVertexIndices = [0, 1, 2, 3, 1, 4, 5, 2]
        float3[] extent = [(0, 0, 0), (4, 2, 0)]
        uniform token subdivisionScheme = "catmullClark"
        int[] holeIndices = [1]
        int[] cornerIndices = [0]
        float[] cornerSharpnesses = [2]
        int[] creaseIndices = [1, 2]
        int[] creaseLengths = [2]
        float[] creaseSharpnesses = [3]
        normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (
            interpolation = "vertex"
        )
        vector3f[] velocities = [(1, 0, 0), (1, 0, 0), (1, 0, 0), (1, 0, 0), (1, 0, 0), (1, 0, 0)]
        vector3f[] accelerations = [(0, 1, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0)]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "faceVarying"
        )
        int[] primvars:st:indices = [0, 1, 2, 3, 0, 1, 2, 3]
        float[] primvars:area = [4, 4] (
            interpolation = "uniform"
        )
        float[] primvars:weight = [0, 1, 2, 3, 4, 5] (
            interpolation = "varying"
        )
        normal3f[] primvars:normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (
            interpolation = "vertex"
        )
        color3f[] primvars:displayColor = [(1, 0, 0), (0, 1, 0)] (
            interpolation = "uniform"
        )
        int[] primvars:displayColor:indices = [1, 0]
        float[] primvars:displayOpacity = [0.5] (
            interpolation = "constant"
        )
        string primvars:label = "keep me" (
            interpolation = "constant"
        )
        uniform token subsetFamily:materialBind:familyType = "partition"
        rel material:binding = </World/Looks/Grey>

        def GeomSubset "left" (
            prepend apiSchemas = ["MaterialBindingAPI"]
        )
        {
            uniform token elementType = "face"
            uniform token familyName = "materialBind"
            int[] indices = [0]
            rel material:binding = </World/Looks/Red>
        }

        def GeomSubset "right" (
            prepend apiSchemas = ["MaterialBindingAPI"]
        )
        {
            uniform token elementType = "face"
            uniform token familyName = "materialBind"
            int[] indices = [1]
            rel material:binding = </World/Looks/Grey>
        }
    }

    def Mesh "Animated"
    {
        point3f[] points.timeSamples = {
            1: [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
            10: [(0, 0, 2), (1, 0, 2), (1, 1, 2), (0, 1, 2)],
        }
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        uniform token subdivisionScheme = "none"
        double3 xformOp:translate.timeSamples = {
            1: (0, 0, 0),
            10: (0, 0, 9),
        }
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }

    def Scope "Looks"
    {
        def Material "Grey"
        {
        }

        def Material "Red"
        {
        }
    }
}
"""

INSTANCED_USDA = """#usda 1.0
(
    defaultPrim = "Set"
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "Set"
{
    def Xform "A" (
        instanceable = true
        references = </Proto>
    )
    {
        double3 xformOp:translate = (-3, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }

    def Xform "B" (
        instanceable = true
        references = </Proto>
    )
    {
        double3 xformOp:translate = (3, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
}

class Xform "Proto"
{
    def Mesh "Tile"
    {
        point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        uniform token subdivisionScheme = "none"
        color3f[] primvars:displayColor = [(0.5, 0.5, 0.5)] (
            interpolation = "constant"
        )
    }
}
"""

CUSTOM = {
    "radiosity": {
        "version": "0.1.0",
        "settings": {"tolerance": 1e-3, "max_shots": 5000, "adaptive": True},
        "wavelengths": [0.45, 0.55, 0.65],
        "passes": [1, 2, 3],
        "big": [2**40],
        "names": ["white", "red"],
        "flags": [True, False],
        "empty": [],
    },
    "source": "test",
}


# ----------------------------------------------------------------------- helpers
def _resolved(attr, time=Usd.TimeCode.Default()):
    value = attr.Get(time)
    if value is None and attr.GetTimeSamples():
        value = attr.Get(attr.GetTimeSamples()[0])
    return value


def _fan(points, counts, indices):
    """Split every face into triangles around a new centre point (a quad into 4)."""
    points = np.asarray(points, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    centres, new_indices, parent = [], [], []
    start = 0
    for face, count in enumerate(counts):
        ring = indices[start : start + count]
        start += count
        centre = len(points) + len(centres)
        centres.append(points[ring].mean(axis=0))
        for k in range(count):
            new_indices += [centre, ring[k], ring[(k + 1) % count]]
            parent.append(face)
    new_points = np.vstack([points, np.array(centres)])
    new_counts = np.full(len(parent), 3, dtype=np.int32)
    return new_points, new_counts, np.array(new_indices, dtype=np.int32), np.array(parent, dtype=np.int32)


def _instance_roots(prim) -> tuple[str, ...]:
    roots = []
    while prim and not prim.IsPseudoRoot():
        if prim.IsInstance():
            roots.append(str(prim.GetPath()))
        prim = prim.GetParent()
    return tuple(reversed(roots))


def _bake(stage, path, colour=(0.2, 0.4, 0.6), *, with_parent=False) -> MeshBake:
    prim = stage.GetPrimAtPath(path)
    mesh = UsdGeom.Mesh(prim)
    points, counts, indices, parent = _fan(
        _resolved(mesh.GetPointsAttr()),
        _resolved(mesh.GetFaceVertexCountsAttr()),
        _resolved(mesh.GetFaceVertexIndicesAttr()),
    )
    # colours vary over the mesh so a wrong ordering would show
    ramp = np.linspace(0.5, 1.0, len(points))[:, None]
    display = ramp * np.asarray(colour, dtype=np.float64)[None, :]
    return MeshBake(
        prim_path=str(path),
        instance_roots=_instance_roots(prim),
        points=points,
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        radiance=display * 7.0,
        display_color=display,
        face_parent=parent if with_parent else None,
    )


def _all_meshes(stage):
    return [
        p.GetPath()
        for p in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))
        if p.IsA(UsdGeom.Mesh)
    ]


def _assert_shows(stage, bake: MeshBake, time=Usd.TimeCode.Default()):
    prim = stage.GetPrimAtPath(bake.prim_path)
    assert prim and prim.IsA(UsdGeom.Mesh), bake.prim_path
    assert not prim.IsInstanceProxy(), f"{bake.prim_path} is still inside an instance"
    mesh = UsdGeom.Mesh(prim)
    f32 = np.float32
    np.testing.assert_allclose(np.array(mesh.GetPointsAttr().Get(time)), bake.points.astype(f32), rtol=1e-6)
    np.testing.assert_array_equal(np.array(mesh.GetFaceVertexCountsAttr().Get(time)), bake.face_vertex_counts)
    np.testing.assert_array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get(time)), bake.face_vertex_indices)
    extent = np.array(mesh.GetExtentAttr().Get(time))
    np.testing.assert_allclose(extent, [bake.points.min(0), bake.points.max(0)], rtol=1e-6, atol=1e-9)
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    colour = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    assert colour.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.array(colour.ComputeFlattened(time)), bake.display_color.astype(f32), rtol=1e-6)
    radiance = UsdGeom.PrimvarsAPI(prim).GetPrimvar("radiosity:radiance")
    assert radiance.GetAttr().GetName() == RADIANCE_PRIMVAR
    assert radiance.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.array(radiance.ComputeFlattened(time)), bake.radiance.astype(f32), rtol=1e-6)


def _metrics(stage) -> dict:
    return {
        "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage),
        "upAxis": UsdGeom.GetStageUpAxis(stage),
        "defaultPrim": stage.GetRootLayer().defaultPrim,
        "start": stage.GetStartTimeCode(),
        "end": stage.GetEndTimeCode(),
        "tcps": stage.GetTimeCodesPerSecond(),
        "fps": stage.GetFramesPerSecond(),
    }


def _open(path) -> Usd.Stage:
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


@pytest.fixture
def small(tmp_path) -> Path:
    path = tmp_path / "in" / "small.usda"
    path.parent.mkdir()
    path.write_text(SMALL_USDA)
    return path


@pytest.fixture
def instanced(tmp_path) -> Path:
    path = tmp_path / "instanced.usda"
    path.write_text(INSTANCED_USDA)
    return path


def _corpus_copy(tmp_path, rel) -> Path:
    """The corpus file itself (read only); the output goes to tmp_path."""
    path = CORPUS / rel
    assert path.is_file(), path
    return path


# ------------------------------------------------------------------ the overlay
def test_overlay_shows_new_geometry_and_colours(small, tmp_path):
    stage = _open(small)
    bakes = [_bake(stage, "/World/Quads", (1.0, 0.5, 0.25)), _bake(stage, "/World/Animated", (0.1, 0.9, 0.3))]
    before = small.read_bytes()
    out = tmp_path / "out.usda"
    write_bake(small, out, bakes, custom_layer_data=CUSTOM)

    assert small.read_bytes() == before
    result = _open(out)
    for bake in bakes:
        _assert_shows(result, bake)
    # the mesh occurrence was not baked to the same values as the input
    assert len(result.GetPrimAtPath("/World/Quads").GetAttribute("points").Get()) == 8
    assert validate_output(out) == []


def test_overlay_sublayers_the_input_by_relative_path(small, tmp_path):
    stage = _open(small)
    out_dir = tmp_path / "baked"
    out_dir.mkdir()
    out = out_dir / "out.usda"
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data={})
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["../in/small.usda"]
    # the output's own layer holds only overs: the input stays the definition
    assert all(p.specifier == Sdf.SpecifierOver for p in layer.rootPrims)
    # the pair still composes after moving both together
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path / "in", moved / "in")
    shutil.copytree(out_dir, moved / "baked")
    _assert_shows(_open(moved / "baked" / "out.usda"), _bake(stage, "/World/Quads"))


def test_same_directory_sublayer_is_dot_relative(small):
    stage = _open(small)
    out = small.parent / "small_baked.usda"
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data={})
    assert list(Sdf.Layer.FindOrOpen(str(out)).subLayerPaths) == ["./small.usda"]


def test_stage_metrics_of_the_root_layer_are_copied(small, tmp_path):
    stage = _open(small)
    out = tmp_path / "out.usda"
    write_bake(small, out, [_bake(stage, "/World/Animated")], custom_layer_data={})
    result = _open(out)
    assert _metrics(result) == _metrics(stage)
    assert _metrics(result)["metersPerUnit"] == 0.01 and _metrics(result)["upAxis"] == "Z"
    root = result.GetRootLayer()
    assert root.pseudoRoot.GetInfo("kilogramsPerUnit") == 0.5
    # the input's time samples keep their times (a different timeCodesPerSecond would rescale them)
    xf = result.GetPrimAtPath("/World/Animated").GetAttribute("xformOp:translate")
    assert xf.GetTimeSamples() == [1.0, 10.0]


@needs_corpus
@pytest.mark.parametrize(
    "rel, mpu, up",
    [(CORNELL_MM, 0.001, "Y"), (CORNELL_PABLODE, 1.0, "Z"), (CUBES_INSTANCED, 0.01, "Y"), (TORCH, 0.01, "Z")],
)
def test_corpus_stage_metrics(tmp_path, rel, mpu, up):
    src = _corpus_copy(tmp_path, rel)
    stage = _open(src)
    mesh = _all_meshes(stage)[0]
    out = tmp_path / "out.usda"
    write_bake(src, out, [_bake(stage, mesh)], custom_layer_data={})
    result = _open(out)
    assert _metrics(result) == _metrics(stage)
    assert (UsdGeom.GetStageMetersPerUnit(result), UsdGeom.GetStageUpAxis(result)) == (mpu, up)
    # unauthored in the input (cubeSbdv, torch): written as composed, so the output declares them
    root = result.GetRootLayer().pseudoRoot
    assert root.HasInfo("metersPerUnit") and root.HasInfo("upAxis")


def test_custom_layer_data_round_trips(small, tmp_path):
    stage = _open(small)
    out = tmp_path / "out.usdc"
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data=CUSTOM)
    assert read_custom_layer_data(out) == CUSTOM
    # numpy values are accepted and come back as plain numbers
    data = {"n": np.int64(3), "x": np.float64(0.5), "v": np.array([1.0, 2.0])}
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data=data)
    assert read_custom_layer_data(out) == {"n": 3, "x": 0.5, "v": [1.0, 2.0]}


@pytest.mark.parametrize(
    "bad",
    [{"x": None}, {"x": [1, "a"]}, {"x": [[1, 2]]}, {1: "int key"}, {"x": float("nan")}, {"x": object()}, {"x": [{"a": 1}]}],
)
def test_unsupported_custom_layer_data_is_refused(small, tmp_path, bad):
    stage = _open(small)
    out = tmp_path / "out.usda"
    with pytest.raises(OutputError):
        write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data=bad)
    assert not out.exists()


# ---------------------------------------------------- topology-dependent attributes
def test_topology_dependent_attributes_are_blocked(small, tmp_path):
    stage = _open(small)
    out = tmp_path / "out.usda"
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data={})
    result = _open(out)
    prim = result.GetPrimAtPath("/World/Quads")
    for name in usd_writer.TOPOLOGY_DEPENDENT_ATTRIBUTES:
        attr = prim.GetAttribute(name)
        assert stage.GetPrimAtPath("/World/Quads").GetAttribute(name).HasAuthoredValue(), name
        assert not attr.HasAuthoredValue(), f"{name} should be blocked"
        assert attr.Get() is None, name
    primvars = UsdGeom.PrimvarsAPI(prim)
    for name in ("st", "area", "weight", "normals"):
        pv = primvars.GetPrimvar(name)
        assert not pv.HasAuthoredValue(), f"primvars:{name} should be blocked"
        assert not pv.IsIndexed(), f"primvars:{name}:indices should be blocked"
    # the old uniform, indexed displayColor is replaced, its stale indices blocked
    colour = primvars.GetPrimvar("displayColor")
    assert not colour.IsIndexed() and colour.GetInterpolation() == "vertex"
    assert len(colour.Get()) == len(prim.GetAttribute("points").Get())
    # constant primvars do not depend on the topology: kept
    assert primvars.GetPrimvar("label").Get() == "keep me"
    assert list(primvars.GetPrimvar("displayOpacity").Get()) == [0.5]
    # GeomSubsets are made inactive: their face indices no longer match
    assert UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim)) == []
    assert not result.GetPrimAtPath("/World/Quads/left").IsActive()
    assert validate_output(out) == []


def test_face_parent_remaps_face_subsets(small, tmp_path):
    stage = _open(small)
    bake = _bake(stage, "/World/Quads", with_parent=True)
    out = tmp_path / "out.usda"
    write_bake(small, out, [bake], custom_layer_data={})
    result = _open(out)
    left = UsdGeom.Subset(result.GetPrimAtPath("/World/Quads/left"))
    right = UsdGeom.Subset(result.GetPrimAtPath("/World/Quads/right"))
    assert left.GetPrim().IsActive() and right.GetPrim().IsActive()
    assert list(left.GetIndicesAttr().Get()) == [0, 1, 2, 3]  # the 4 triangles of face 0
    assert list(right.GetIndicesAttr().Get()) == [4, 5, 6, 7]
    assert validate_output(out) == []


def test_double_sided_is_authored_only_when_given(small, tmp_path):
    stage = _open(small)
    quads, animated = _bake(stage, "/World/Quads"), _bake(stage, "/World/Animated")
    quads.double_sided = True
    out = tmp_path / "out.usda"
    write_bake(small, out, [quads, animated], custom_layer_data={})
    result = _open(out)
    assert UsdGeom.Mesh(result.GetPrimAtPath("/World/Quads")).GetDoubleSidedAttr().Get() is True
    assert not UsdGeom.Mesh(result.GetPrimAtPath("/World/Animated")).GetDoubleSidedAttr().HasAuthoredValue()
    assert validate_output(out) == []


def test_time_sampled_points_are_overridden(small, tmp_path):
    stage = _open(small)
    bake = _bake(stage, "/World/Animated")
    out = tmp_path / "out.usda"
    write_bake(small, out, [bake], custom_layer_data={})
    result = _open(out)
    points = result.GetPrimAtPath("/World/Animated").GetAttribute("points")
    for t in (1.0, 5.5, 10.0, 100.0):
        _assert_shows(result, bake, Usd.TimeCode(t))
        # the input had different points at these times
        assert len(stage.GetPrimAtPath("/World/Animated").GetAttribute("points").Get(t)) == 4
    assert points.GetResolveInfo(Usd.TimeCode(5.5)).GetSource() == Usd.ResolveInfoSourceDefault


@needs_corpus
def test_topology_only_in_time_samples_is_overridden(tmp_path):
    src = _corpus_copy(tmp_path, TORCH)
    stage = _open(src)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Mesh/mesh_0"))
    assert mesh.GetPointsAttr().Get() is None and mesh.GetFaceVertexCountsAttr().GetTimeSamples() == [1.0]
    bake = _bake(stage, "/Mesh/mesh_0")
    out = tmp_path / "torch_baked.usda"
    write_bake(src, out, [bake], custom_layer_data={})
    result = _open(out)
    for t in (Usd.TimeCode(1.0), Usd.TimeCode.Default()):
        _assert_shows(result, bake, t)
    # orientation is left as authored (the bake is already in that orientation)
    assert UsdGeom.Mesh(result.GetPrimAtPath("/Mesh/mesh_0")).GetOrientationAttr().Get() == "leftHanded"
    assert validate_output(out, baseline=src) == []


# ------------------------------------------------------------------ instancing
def test_instanced_occurrences_get_their_own_colours(instanced, tmp_path):
    stage = _open(instanced)
    assert stage.GetPrimAtPath("/Set/A/Tile").IsInstanceProxy()
    red = _bake(stage, "/Set/A/Tile", (1.0, 0.0, 0.0))
    blue = _bake(stage, "/Set/B/Tile", (0.0, 0.0, 1.0))
    blue.instance_roots = ()  # the writer finds the instanceable ancestors itself
    assert red.instance_roots == ("/Set/A",)
    out = tmp_path / "out.usda"
    write_bake(instanced, out, [red, blue], custom_layer_data={})
    result = _open(out)
    assert not result.GetPrimAtPath("/Set/A").IsInstance()
    assert not result.GetPrimAtPath("/Set/B").IsInstance()
    _assert_shows(result, red)
    _assert_shows(result, blue)
    colours = [
        np.array(UsdGeom.PrimvarsAPI(result.GetPrimAtPath(p)).GetPrimvar("displayColor").Get())
        for p in ("/Set/A/Tile", "/Set/B/Tile")
    ]
    assert colours[0][:, 0].min() > 0.4 and colours[0][:, 2].max() == 0
    assert colours[1][:, 2].min() > 0.4 and colours[1][:, 0].max() == 0
    # the shared prototype source is untouched
    assert len(result.GetPrimAtPath("/Proto/Tile").GetAttribute("points").Get()) == 4
    assert validate_output(out) == []


@needs_corpus
def test_corpus_instances_are_deinstanced_per_occurrence(tmp_path):
    src = _corpus_copy(tmp_path, CUBES_INSTANCED)
    stage = _open(src)
    inside = "/instanced_parent/primWithLocalXform/Child"
    nested = "/instanced_Rotated/Rotate135/Rot45/Rot45/Rot45/CubeRot45"
    assert stage.GetPrimAtPath(inside).IsInstanceProxy() and stage.GetPrimAtPath(nested).IsInstanceProxy()
    bakes = [_bake(stage, inside, (1, 0, 0)), _bake(stage, nested, (0, 1, 0))]
    out = tmp_path / "cubes_baked.usda"
    write_bake(src, out, bakes, custom_layer_data={})
    result = _open(out)
    for bake in bakes:
        _assert_shows(result, bake)
    assert not result.GetPrimAtPath("/instanced_parent").IsInstance()
    # the other occurrences of the same source keep their 8 points
    for other in ("/_parent/primWithLocalXform/Child", "/uninstanced_parent/primWithLocalXform/Child"):
        assert len(result.GetPrimAtPath(other).GetAttribute("points").Get()) == 8
    assert validate_output(out, baseline=src) == []


@needs_corpus
def test_corpus_every_mesh_of_geom_subsets_scene(tmp_path):
    src = _corpus_copy(tmp_path, GEOM_SUBSETS)
    stage = _open(src)
    bakes = [_bake(stage, p) for p in _all_meshes(stage)]
    assert any(b.instance_roots for b in bakes) and len(bakes) == 24
    out = tmp_path / "subsets_baked.usda"
    write_bake(src, out, bakes, custom_layer_data={"meshes": len(bakes)})
    result = _open(out)
    for bake in bakes:
        _assert_shows(result, bake)
    hole = result.GetPrimAtPath("/Geom/PolygonMeshWithHole0")
    assert hole.GetAttribute("holeIndices").Get() is None
    assert not UsdGeom.PrimvarsAPI(hole).GetPrimvar("displayColor").IsIndexed()
    assert not UsdGeom.PrimvarsAPI(hole).GetPrimvar("colorUniform").HasAuthoredValue()
    assert UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(hole)) == []
    # the input's own problems (no valid defaultPrim, textures not copied) stay;
    # none is new
    assert validate_output(out) != []
    assert validate_output(out, baseline=src) == []


@needs_corpus
@pytest.mark.parametrize("rel", [CORNELL_MM, CORNELL_PABLODE])
def test_corpus_cornell_boxes_bake_valid(tmp_path, rel):
    src = _corpus_copy(tmp_path, rel)
    stage = _open(src)
    bakes = [_bake(stage, p, (0.3 + 0.04 * i, 0.5, 0.7)) for i, p in enumerate(_all_meshes(stage))]
    before = src.read_bytes()
    out = tmp_path / "cornell_baked.usdc"
    write_bake(src, out, bakes, custom_layer_data=CUSTOM)
    assert src.read_bytes() == before
    result = _open(out)
    for bake in bakes:
        _assert_shows(result, bake)
    assert _metrics(result) == _metrics(stage)
    assert validate_output(out) == []


# ------------------------------------------------------------------ validation
def _author_by_hand(path, edit):
    layer = Sdf.Layer.FindOrOpen(str(path))
    edit(layer)
    assert layer.Save()


def _bad_vertex_primvar(layer):
    spec = layer.GetPrimAtPath("/World/Quads")
    attr = Sdf.AttributeSpec(spec, "primvars:bad", Sdf.ValueTypeNames.FloatArray)
    attr.default = [1.0, 2.0, 3.0]
    attr.SetInfo("interpolation", "vertex")


def _bad_face_varying(layer):
    spec = layer.GetPrimAtPath("/World/Quads")
    attr = Sdf.AttributeSpec(spec, "primvars:st2", Sdf.ValueTypeNames.TexCoord2fArray)
    attr.default = [(0, 0)] * 5
    attr.SetInfo("interpolation", "faceVarying")


def _bad_index(layer):
    spec = layer.GetPrimAtPath("/World/Quads")
    values = list(spec.attributes["faceVertexIndices"].default)
    values[-1] = 99
    spec.attributes["faceVertexIndices"].default = values


def _unblock_holes(layer):
    spec = layer.GetPrimAtPath("/World/Quads")
    spec.attributes["holeIndices"].default = [42]


def _no_up_axis(layer):
    layer.pseudoRoot.ClearInfo("upAxis")


@pytest.mark.parametrize(
    "edit, expect",
    [
        (_bad_vertex_primvar, "primvars:bad"),
        (_bad_face_varying, "primvars:st2"),
        (_bad_index, "invalid topology"),
        (_unblock_holes, "holeIndices"),
        (_no_up_axis, "MissingUpAxisMetadata"),
    ],
)
def test_validate_output_reports_a_broken_output(small, tmp_path, edit, expect):
    stage = _open(small)
    out = tmp_path / "out.usda"
    write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data={})
    assert validate_output(out) == []
    _author_by_hand(out, edit)
    problems = validate_output(out)
    assert problems, "the broken output was not reported"
    assert any(expect in p for p in problems), problems
    assert all("\n" not in p for p in problems)
    # a baseline does not hide problems the input does not have
    assert any(expect in p for p in validate_output(out, baseline=small))


def test_validate_output_on_a_missing_file(tmp_path):
    problems = validate_output(tmp_path / "nope.usda")
    assert len(problems) == 1 and "cannot open" in problems[0]


def test_validators_that_run():
    names = validator_names()
    for expected in (
        "usdValidation:CompositionErrorTest",
        "usdValidation:StageMetadataChecker",
        "usdValidation:AttributeTypeMismatch",
        "usdGeomValidators:StageMetadataChecker",
        "usdGeomValidators:SubsetFamilies",
        "usdShadeValidators:MaterialBindingApiAppliedValidator",
    ):
        assert expected in names


# ------------------------------------------------------------------ flatten
def test_flatten_gives_a_standalone_stage_with_the_same_values(small, instanced, tmp_path):
    for src, paths in ((small, ["/World/Quads", "/World/Animated"]), (instanced, ["/Set/A/Tile", "/Set/B/Tile"])):
        stage = _open(src)
        bakes = [_bake(stage, p, (0.9, 0.1 * i, 0.2)) for i, p in enumerate(paths)]
        over = tmp_path / f"{src.stem}_over.usda"
        flat = tmp_path / f"{src.stem}_flat.usda"
        write_bake(src, over, bakes, custom_layer_data=CUSTOM)
        write_bake(src, flat, bakes, custom_layer_data=CUSTOM, flatten=True)
        a, b = _open(over), _open(flat)
        assert list(b.GetRootLayer().subLayerPaths) == []
        assert [layer.realPath for layer in b.GetUsedLayers() if layer.realPath] == [str(flat)]
        assert str(src.name) not in flat.read_text()
        assert _metrics(b) == _metrics(a) == _metrics(stage)
        assert read_custom_layer_data(flat) == CUSTOM
        for bake in bakes:
            _assert_shows(b, bake)
        # every composed attribute value agrees, baked prims or not
        for prim in Usd.PrimRange.Stage(a, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            other = b.GetPrimAtPath(prim.GetPath())
            assert other, prim.GetPath()
            for attr in prim.GetAttributes():
                assert other.GetAttribute(attr.GetName()).Get() == attr.Get(), attr.GetPath()
        xf = b.GetPrimAtPath("/World/Animated").GetAttribute("xformOp:translate") if src == small else None
        if xf is not None:
            assert xf.GetTimeSamples() == [1.0, 10.0]
        assert validate_output(flat) == []


# ------------------------------------------------------------------ formats, atomicity
@pytest.mark.parametrize("ext, magic", [(".usda", b"#usda"), (".usdc", b"PXR-USDC"), (".usd", b"PXR-USDC")])
def test_output_formats(small, tmp_path, ext, magic):
    stage = _open(small)
    bake = _bake(stage, "/World/Quads")
    out = tmp_path / f"out{ext}"
    write_bake(small, out, [bake], custom_layer_data={"a": 1})
    assert out.read_bytes().startswith(magic)
    _assert_shows(_open(out), bake)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["in", out.name])


def _listing(directory):
    return sorted(p.name for p in Path(directory).iterdir())


def test_failed_export_leaves_no_output(small, tmp_path, monkeypatch):
    stage = _open(small)
    bake = _bake(stage, "/World/Quads")
    out = tmp_path / "out.usda"
    seen = []

    def half_written(layer, path):
        seen.append(path)
        assert os.path.dirname(path) == str(tmp_path) and path.endswith(".usda")
        Path(path).write_text("#usda 1.0\n(\n  half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(usd_writer, "_export_layer", half_written)
    with pytest.raises(RuntimeError, match="disk full"):
        write_bake(small, out, [bake], custom_layer_data={})
    assert seen and not os.path.exists(seen[0])
    assert not out.exists()
    assert _listing(tmp_path) == ["in"]

    # an earlier output survives a failed rewrite unchanged
    monkeypatch.undo()
    write_bake(small, out, [bake], custom_layer_data={"run": 1})
    good = out.read_bytes()
    monkeypatch.setattr(usd_writer, "_export_layer", half_written)
    with pytest.raises(RuntimeError):
        write_bake(small, out, [bake], custom_layer_data={"run": 2})
    assert out.read_bytes() == good
    assert _listing(tmp_path) == ["in", "out.usda"]


def test_failed_replace_leaves_no_temporary(small, tmp_path, monkeypatch):
    stage = _open(small)
    out = tmp_path / "out.usdc"

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(usd_writer.os, "replace", refuse)
    with pytest.raises(OutputError) as info:
        write_bake(small, out, [_bake(stage, "/World/Quads")], custom_layer_data={})
    assert "\n" not in str(info.value)
    assert _listing(tmp_path) == ["in"]


def test_rewriting_an_output_is_seen_by_a_new_stage(small, tmp_path):
    stage = _open(small)
    out = tmp_path / "out.usda"
    first = _bake(stage, "/World/Quads", (1, 0, 0))
    second = _bake(stage, "/World/Quads", (0, 1, 0))
    write_bake(small, out, [first], custom_layer_data={})
    held = _open(out)  # keeps the layer open in this process
    write_bake(small, out, [second], custom_layer_data={})
    _assert_shows(_open(out), second)
    del held


# ------------------------------------------------------------------ errors
def _assert_one_line_error(exc_info, *words):
    message = str(exc_info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, message


def test_output_equal_to_input_is_refused(small, tmp_path):
    stage = _open(small)
    bake = _bake(stage, "/World/Quads")
    before = small.read_bytes()
    link = tmp_path / "link.usda"
    link.symlink_to(small)
    for same in (small, small.parent / ".." / "in" / "small.usda", link):
        with pytest.raises(OutputError) as info:
            write_bake(small, same, [bake], custom_layer_data={})
        _assert_one_line_error(info, "output is the input")
    assert small.read_bytes() == before


def test_output_that_the_input_is_composed_from_is_refused(small, tmp_path):
    (tmp_path / "in" / "base.usda").write_text('#usda 1.0\n(\n    subLayers = [@./small.usda@]\n)\n')
    base = tmp_path / "in" / "base.usda"
    stage = _open(base)
    before = small.read_bytes()
    with pytest.raises(OutputError) as info:
        write_bake(base, small, [_bake(stage, "/World/Quads")], custom_layer_data={})
    _assert_one_line_error(info, "composed from")
    assert small.read_bytes() == before


@pytest.mark.parametrize(
    "where, words",
    [
        ("missing/out.usda", ("does not exist",)),
        ("in/small.usda/out.usda", ("does not exist",)),
        ("out.usdz", ("extension",)),
        ("out.txt", ("extension",)),
        ("in", ("extension",)),
    ],
)
def test_bad_output_paths(small, tmp_path, where, words):
    stage = _open(small)
    with pytest.raises(OutputError) as info:
        write_bake(small, tmp_path / where, [_bake(stage, "/World/Quads")], custom_layer_data={})
    _assert_one_line_error(info, *words)


def test_output_directory_that_is_a_directory_name(small, tmp_path):
    (tmp_path / "dir.usda").mkdir()
    stage = _open(small)
    with pytest.raises(OutputError) as info:
        write_bake(small, tmp_path / "dir.usda", [_bake(stage, "/World/Quads")], custom_layer_data={})
    _assert_one_line_error(info, "directory")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_output_directory(small, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    stage = _open(small)
    try:
        with pytest.raises(OutputError) as info:
            write_bake(small, locked / "out.usda", [_bake(stage, "/World/Quads")], custom_layer_data={})
        _assert_one_line_error(info, "not writable")
    finally:
        locked.chmod(0o700)


def test_unwritable_output_directory_as_reported_by_the_os(small, tmp_path, monkeypatch):
    real_access = os.access
    monkeypatch.setattr(usd_writer.os, "access", lambda p, mode: False if str(p) == str(tmp_path) else real_access(p, mode))
    stage = _open(small)
    with pytest.raises(OutputError) as info:
        write_bake(small, tmp_path / "out.usda", [_bake(stage, "/World/Quads")], custom_layer_data={})
    _assert_one_line_error(info, "not writable")


def test_missing_input(tmp_path):
    with pytest.raises(SceneError):
        write_bake(tmp_path / "nope.usda", tmp_path / "out.usda", [], custom_layer_data={})


def _broken(bake: MeshBake, **changes) -> MeshBake:
    fields = dict(bake.__dict__)
    fields.update(changes)
    return MeshBake(**fields)


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(prim_path="/World/Nope"), ("/World/Nope", "no such prim")),
        (dict(prim_path="/World/Looks"), ("/World/Looks", "not a Mesh")),
        (dict(prim_path="World/Quads"), ("absolute",)),
        (dict(face_vertex_indices=np.array([0, 1, 99] * 8, dtype=np.int32)), ("out of range",)),
        (dict(face_vertex_counts=np.array([3] * 7, dtype=np.int32)), ("sums to",)),
        (dict(face_vertex_counts=np.array([2, 2] + [3] * 6 + [2], dtype=np.int32)), ("fewer than 3",)),
        (dict(points=np.zeros((8, 2))), ("points", "shape")),
        (dict(radiance=np.zeros((3, 3))), ("radiance", "one per point")),
        (dict(display_color=np.full((8, 3), np.nan)), ("display_color", "NaN")),
        (dict(face_vertex_indices=np.zeros(24, dtype=np.float64)), ("integers",)),
        (dict(instance_roots=("/Elsewhere",)), ("not an ancestor",)),
        (dict(face_parent=np.array([0, 1, 2, 3, 4, 5, 6, 7], dtype=np.int32)), ("face_parent", "out of range")),
    ],
)
def test_inconsistent_mesh_bakes_are_refused(small, tmp_path, change, words):
    stage = _open(small)
    bake = _broken(_bake(stage, "/World/Quads"), **change)
    out = tmp_path / "out.usda"
    with pytest.raises(OutputError) as info:
        write_bake(small, out, [bake], custom_layer_data={})
    _assert_one_line_error(info, *words)
    assert not out.exists()


def test_a_mesh_baked_twice_is_refused(small, tmp_path):
    stage = _open(small)
    bake = _bake(stage, "/World/Quads")
    with pytest.raises(OutputError) as info:
        write_bake(small, tmp_path / "out.usda", [bake, bake], custom_layer_data={})
    _assert_one_line_error(info, "/World/Quads", "twice")
