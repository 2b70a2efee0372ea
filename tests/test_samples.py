"""Structural checks of the sample scenes in samples/, read back with pxr.

Every fact is recomputed from the files themselves (points, topology, bound
materials, composed transforms), not taken from the builders' own checks.
"""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib
import warnings
from collections import Counter

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade

from radiosity_usd.errors import OutputError, SchemaError
from radiosity_usd.scenes import samples

SAMPLES_DIR = pathlib.Path(__file__).resolve().parents[1] / "samples"
SAMPLE_FILES = ("cornell_box.usda", "furnace_box.usda", "parallel_squares.usda", "emitter_blocker.usda",
                "box_under_light.usda", "chair_under_light.usda", "sharp_penumbra.usda")
CORNELL_DATA = json.loads((SAMPLES_DIR / "cornell_box_data.json").read_text())


# ---------------------------------------------------------------- helpers

def _open(path) -> Usd.Stage:
    stage = Usd.Stage.Open(str(path))
    assert stage is not None, path
    return stage


def _meshes(stage):
    return [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]


def _world_faces(mesh):
    """The mesh's faces as a list of (k, 3) arrays of world-space points, in authored order."""
    m = np.array(mesh.ComputeLocalToWorldTransform(Usd.TimeCode.Default()), dtype=np.float64)
    pts = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    pts = np.column_stack([pts, np.ones(len(pts))]) @ m            # row vectors: p' = [p, 1] M
    pts = pts[:, :3]
    counts = list(mesh.GetFaceVertexCountsAttr().Get())
    idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)])
    return [pts[idx[starts[f]:starts[f + 1]]] for f in range(len(counts))]


def _face_indices(mesh):
    counts = list(mesh.GetFaceVertexCountsAttr().Get())
    idx = list(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    return [idx[starts[f]:starts[f + 1]] for f in range(len(counts))]


def _normal(face):
    """Unit right-hand-rule normal of a polygon (Newell's area vector, fine for non-planar quads)."""
    n = 0.5 * np.cross(face, np.roll(face, -1, axis=0)).sum(axis=0)
    return n / np.linalg.norm(n)


def _surface(prim):
    """(diffuseColor, emissiveColor) of the UsdPreviewSurface bound to prim, as float64 arrays."""
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    assert material, f"{prim.GetPath()} has no bound material"
    shader = material.ComputeSurfaceSource()[0]
    assert shader and shader.GetIdAttr().Get() == "UsdPreviewSurface", prim.GetPath()

    def get(name):
        inp = shader.GetInput(name)
        return np.array(inp.Get(), dtype=np.float64) if inp and inp.Get() is not None else np.zeros(3)

    return get("diffuseColor"), get("emissiveColor")


def _load_build_script():
    spec = importlib.util.spec_from_file_location("build_samples", SAMPLES_DIR / "build_samples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _analytic(stage):
    return stage.GetRootLayer().customLayerData[samples.PROVENANCE_KEY]["analytic"]


# ---------------------------------------------------------------- all samples

@pytest.mark.parametrize("name", SAMPLE_FILES)
def test_sample_meshes_are_well_formed(name):
    stage = _open(SAMPLES_DIR / name)
    assert stage.GetDefaultPrim(), "a sample must name its default prim"
    meshes = _meshes(stage)
    assert meshes
    for mesh in meshes:
        path = mesh.GetPath()
        assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none, path
        assert mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded, path
        pts = np.array(mesh.GetPointsAttr().Get())
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
        assert counts.sum() == len(idx) and idx.min() >= 0 and idx.max() < len(pts), path
        extent = np.array(mesh.GetExtentAttr().Get())
        np.testing.assert_allclose(extent, [pts.min(axis=0), pts.max(axis=0)], err_msg=str(path))
        rho, le = _surface(mesh.GetPrim())
        assert np.all((rho >= 0) & (rho < 1)), path
        assert np.all(le >= 0), path


def test_samples_match_their_builders(tmp_path):
    build = _load_build_script()
    assert sorted(build.SAMPLES) == sorted(SAMPLE_FILES)
    for written in build.build(tmp_path):
        committed = SAMPLES_DIR / written.name
        assert written.read_text() == committed.read_text(), (
            f"samples/{written.name} is stale: run `python samples/build_samples.py`")


# ---------------------------------------------------------------- furnace box

def test_furnace_box_is_closed_and_faces_inward():
    stage = _open(SAMPLES_DIR / "furnace_box.usda")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    (mesh,) = _meshes(stage)
    faces = _face_indices(mesh)
    assert len(faces) == 6 and all(len(f) == 4 for f in faces)
    # every edge is shared by exactly two faces, and they traverse it in opposite directions
    undirected = Counter(frozenset(e) for f in faces for e in zip(f, f[1:] + f[:1]))
    directed = Counter(e for f in faces for e in zip(f, f[1:] + f[:1]))
    assert set(undirected.values()) == {2} and len(undirected) == 12
    assert set(directed.values()) == {1}
    world = _world_faces(mesh)
    centre = np.vstack(world).mean(axis=0)
    for face in world:
        assert _normal(face) @ (centre - face.mean(axis=0)) > 0
    rho, le = _surface(mesh.GetPrim())
    np.testing.assert_allclose(rho, 0.5)
    np.testing.assert_allclose(le, 1.0)
    np.testing.assert_allclose(_analytic(stage)["radiosity_W_m2"], 2 * math.pi)


def test_furnace_box_split_meshes_share_one_material_and_close(tmp_path):
    path = samples.furnace_box(tmp_path / "split.usda", size=(2.0, 1.0, 0.5), reflectance=(0.2, 0.4, 0.6),
                               emission=(1.0, 2.0, 3.0), split_meshes=True)
    stage = _open(path)
    meshes = _meshes(stage)
    assert len(meshes) == 6 and all(len(_face_indices(m)) == 1 for m in meshes)
    bound = {UsdShade.MaterialBindingAPI(m.GetPrim()).ComputeBoundMaterial()[0].GetPath() for m in meshes}
    assert len(bound) == 1
    faces = [f for m in meshes for f in _world_faces(m)]
    key = lambda p: tuple(np.round(p, 9))
    edges = Counter(frozenset((key(a), key(b))) for f in faces for a, b in zip(f, np.roll(f, -1, axis=0)))
    assert set(edges.values()) == {2} and len(edges) == 12
    np.testing.assert_allclose(np.ptp(np.vstack(faces), axis=0), (2.0, 1.0, 0.5))
    for face in faces:
        assert _normal(face) @ (0.0 - face.mean(axis=0)) > 0
    rho, le = _surface(meshes[0].GetPrim())
    np.testing.assert_allclose(rho, (0.2, 0.4, 0.6), rtol=1e-6)
    np.testing.assert_allclose(le, (1.0, 2.0, 3.0))
    expected = math.pi * np.array([1.0, 2.0, 3.0]) / (1.0 - np.array([0.2, 0.4, 0.6]))
    np.testing.assert_allclose(_analytic(stage)["radiosity_W_m2"], expected)


def _rotation_translation():
    # rotate 90 degrees about +y (row-vector convention: x -> -z, z -> x), scale 2, then translate
    m = np.zeros((4, 4))
    m[0, 2] = -2.0
    m[1, 1] = 2.0
    m[2, 0] = 2.0
    m[3] = (10.0, -5.0, 3.0, 1.0)
    return m


def test_world_transform_is_applied_above_the_geometry(tmp_path):
    m = _rotation_translation()
    path = samples.furnace_box(tmp_path / "moved.usda", meters_per_unit=0.01, world_transform=m)
    stage = _open(path)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    world = stage.GetDefaultPrim()
    np.testing.assert_allclose(np.array(UsdGeom.Xformable(world).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default())), m)
    (mesh,) = _meshes(stage)
    faces = _world_faces(mesh)
    np.testing.assert_allclose(np.vstack(faces).mean(axis=0), (10.0, -5.0, 3.0), atol=1e-12)
    np.testing.assert_allclose(np.ptp(np.vstack(faces), axis=0), (2.0, 2.0, 2.0))
    for face in faces:
        assert _normal(face) @ ((10.0, -5.0, 3.0) - face.mean(axis=0)) > 0


@pytest.mark.parametrize("bad", [np.eye(3), np.full((4, 4), np.nan),
                                 np.array([[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
                                 np.diag([1.0, 0.0, 1.0, 1.0])])
def test_world_transform_must_be_an_affine_row_vector_matrix(tmp_path, bad):
    with pytest.raises(SchemaError):
        samples.furnace_box(tmp_path / "bad.usda", world_transform=bad)


@pytest.mark.parametrize("kwargs", [dict(reflectance=1.0), dict(reflectance=-0.1), dict(emission=-1.0),
                                    dict(emission=(1.0, 2.0)), dict(size=(1.0, 0.0, 1.0)),
                                    dict(meters_per_unit=0.0), dict(reflectance=float("nan"))])
def test_furnace_box_rejects_bad_parameters(tmp_path, kwargs):
    with pytest.raises(SchemaError):
        samples.furnace_box(tmp_path / "bad.usda", **kwargs)


def test_builders_write_usd_files_only(tmp_path):
    with pytest.raises(OutputError):
        samples.furnace_box(tmp_path / "box.txt")
    binary = samples.furnace_box(tmp_path / "box.usdc")
    assert binary.read_bytes().startswith(b"PXR-USDC")
    assert len(_meshes(_open(binary))) == 1


# ---------------------------------------------------------------- parallel squares

def _single_face(stage, path):
    (face,) = _world_faces(UsdGeom.Mesh(stage.GetPrimAtPath(path)))
    return face


def test_parallel_squares_face_each_other():
    stage = _open(SAMPLES_DIR / "parallel_squares.usda")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    emitter = _single_face(stage, "/World/Emitter")
    receiver = _single_face(stage, "/World/Receiver")
    np.testing.assert_allclose(_normal(emitter), (0, 0, -1))
    np.testing.assert_allclose(_normal(receiver), (0, 0, 1))
    np.testing.assert_allclose(emitter[:, 2], 1.0)
    np.testing.assert_allclose(receiver[:, 2], 0.0)
    for face in (emitter, receiver):
        np.testing.assert_allclose(face[:, :2].mean(axis=0), (0.0, 0.0), atol=1e-12)
        np.testing.assert_allclose(np.ptp(face[:, :2], axis=0), (1.0, 1.0))
    rho_e, le_e = _surface(stage.GetPrimAtPath("/World/Emitter"))
    rho_r, le_r = _surface(stage.GetPrimAtPath("/World/Receiver"))
    np.testing.assert_allclose(le_e, 1 / math.pi, rtol=1e-7)
    np.testing.assert_allclose([rho_e, rho_r, le_r], 0.0)
    for p in ("/World/Emitter", "/World/Receiver"):
        assert not UsdGeom.Mesh(stage.GetPrimAtPath(p)).GetDoubleSidedAttr().Get()
    np.testing.assert_allclose(_analytic(stage)["form_factor_receiver_to_emitter"], 0.19982490, atol=1e-8)


def test_parallel_squares_parameters_and_transform(tmp_path):
    m = _rotation_translation()
    stage = _open(samples.parallel_squares(tmp_path / "ps.usda", side=2.0, distance=0.5, emission=2.0,
                                           receiver_reflectance=0.3, world_transform=m))
    emitter = _single_face(stage, "/World/Emitter")
    receiver = _single_face(stage, "/World/Receiver")
    # local -z -> world -x after the rotation; the emitter stays 0.5 * 2 away from the receiver
    np.testing.assert_allclose(_normal(emitter), (-1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(_normal(receiver), (1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(emitter[:, 0] - receiver[:, 0].mean(), 1.0)
    rho_r, _ = _surface(stage.GetPrimAtPath("/World/Receiver"))
    np.testing.assert_allclose(rho_r, 0.3, rtol=1e-6)


# ---------------------------------------------------------------- emitter with blocker

def test_emitter_with_blocker_layout():
    stage = _open(SAMPLES_DIR / "emitter_blocker.usda")
    emitter = _single_face(stage, "/World/Emitter")
    blocker_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Blocker"))
    (blocker,) = _world_faces(blocker_mesh)
    receiver_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Receiver"))
    receiver = _world_faces(receiver_mesh)
    np.testing.assert_allclose(_normal(emitter), (0, 0, 1))
    np.testing.assert_allclose(emitter[:, 2], 0.0)
    np.testing.assert_allclose(np.ptp(emitter, axis=0), (1.0, 1.0, 0.0))
    assert blocker_mesh.GetDoubleSidedAttr().Get()
    np.testing.assert_allclose(blocker[:, 2], 0.25)
    np.testing.assert_allclose(np.ptp(blocker, axis=0), (0.5, 0.5, 0.0))
    np.testing.assert_allclose(blocker[:, :2].mean(axis=0), (0.0, 0.0), atol=1e-12)
    assert not receiver_mesh.GetDoubleSidedAttr().Get()
    assert len(receiver) == 24 * 24 and len(receiver_mesh.GetPointsAttr().Get()) == 25 * 25
    for face in receiver:
        np.testing.assert_allclose(_normal(face), (0, 0, -1))
    np.testing.assert_allclose(np.vstack(receiver)[:, 2], 1.0)
    np.testing.assert_allclose(np.ptp(np.vstack(receiver), axis=0), (3.0, 3.0, 0.0))
    for path in ("/World/Blocker", "/World/Receiver"):
        rho, le = _surface(stage.GetPrimAtPath(path))
        np.testing.assert_allclose([rho, le], 0.0)
    rho, le = _surface(stage.GetPrimAtPath("/World/Emitter"))
    np.testing.assert_allclose(rho, 0.0)
    np.testing.assert_allclose(le, 1 / math.pi, rtol=1e-7)


def test_emitter_with_blocker_shift(tmp_path):
    stage = _open(samples.emitter_with_blocker(tmp_path / "shifted.usda", blocker_shift=0.25,
                                               receiver_height=2.0))
    (blocker,) = _world_faces(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Blocker")))
    np.testing.assert_allclose(blocker[:, :2].mean(axis=0), (0.25, 0.0), atol=1e-12)
    (receiver,) = _world_faces(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Receiver")))
    np.testing.assert_allclose(receiver[:, 2], 2.0)


@pytest.mark.parametrize("kwargs", [dict(blocker_height=1.0), dict(blocker_height=0.0),
                                    dict(receiver_divisions=0), dict(receiver_divisions=2.5)])
def test_emitter_with_blocker_rejects_bad_layouts(tmp_path, kwargs):
    with pytest.raises(SchemaError):
        samples.emitter_with_blocker(tmp_path / "bad.usda", **kwargs)


# ---------------------------------------------------------------- Cornell box

CORNELL_CENTRE = np.array([278.0, 274.4, 279.6])
CORNELL_WALLS = ("floor", "ceiling", "back_wall", "right_wall", "left_wall")
CORNELL_BLOCKS = ("short_block", "tall_block")


def _cornell(variant=None):
    stage = _open(SAMPLES_DIR / "cornell_box.usda")
    if variant is not None:
        stage.GetDefaultPrim().GetVariantSet("lightRepresentation").SetVariantSelection(variant)
    return stage


def test_cornell_units_and_variants():
    stage = _cornell()
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.001)
    vset = stage.GetDefaultPrim().GetVariantSet("lightRepresentation")
    assert sorted(vset.GetVariantNames()) == ["both", "emissive_mesh", "rect_light"]
    assert vset.GetVariantSelection() == "emissive_mesh"
    expected = {"emissive_mesh": (True, False), "rect_light": (False, True), "both": (True, True)}
    for variant, (has_mesh, has_rect) in expected.items():
        stage = _cornell(variant)
        assert stage.GetPrimAtPath("/CornellBox/Geometry/light").IsValid() == has_mesh, variant
        assert stage.GetPrimAtPath("/CornellBox/Lights/CeilingLight").IsValid() == has_rect, variant
        assert any(p.HasAPI(UsdLux.LightAPI) for p in stage.Traverse()) == has_rect, variant


def test_cornell_geometry_is_as_published_and_faces_the_right_way():
    stage = _cornell()
    for name, entry in CORNELL_DATA["geometry"].items():
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/CornellBox/Geometry/{name}"))
        faces = _world_faces(mesh)
        published = np.array(entry["quads"])
        offset = np.array([0.0, 0.1, 0.0]) if name == "light" else 0.0
        np.testing.assert_allclose(np.array(faces), published - offset, atol=1e-4, err_msg=name)
        if name in CORNELL_BLOCKS:
            block_centre = np.vstack(faces).mean(axis=0)
            for face in faces:
                assert _normal(face) @ (face.mean(axis=0) - block_centre) > 0, name
        else:
            for face in faces:
                assert _normal(face) @ (CORNELL_CENTRE - face.mean(axis=0)) > 0, name
        assert not mesh.GetDoubleSidedAttr().Get(), name
    (light,) = _world_faces(UsdGeom.Mesh(stage.GetPrimAtPath("/CornellBox/Geometry/light")))
    np.testing.assert_allclose(_normal(light), (0, -1, 0))
    assert light[:, 1].max() < 548.8


def test_cornell_materials_match_the_data():
    stage = _cornell()
    derived = CORNELL_DATA["derived_linear_srgb"]
    for name, mat in CORNELL_DATA["surface_to_material"].items():
        rho, le = _surface(stage.GetPrimAtPath(f"/CornellBox/Geometry/{name}"))
        if mat == "light":
            np.testing.assert_allclose(le, derived["light"]["linear_srgb"], rtol=1e-6)
            np.testing.assert_allclose(rho, 0.0)
        else:
            np.testing.assert_allclose(rho, derived[mat]["D65"]["linear_srgb"], rtol=1e-6)
            np.testing.assert_allclose(le, 0.0)
    spectra = stage.GetPrimAtPath("/CornellBox/Materials/white").GetAttribute("cornell:spectrum:values").Get()
    np.testing.assert_allclose(spectra, CORNELL_DATA["surface_reflectance"]["white"], rtol=1e-6)


def test_cornell_colours_follow_from_the_spectra():
    # recompute the linear sRGB values from the measured spectra with colour-science
    # (adapted from the corpus tool _tools/cornell_spectra_to_rgb.py)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        colour = pytest.importorskip("colour")
    shape = colour.SpectralShape(400, 700, 1)
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    wl = np.arange(400, 701, 1.0)
    xyz_bar = cmfs.values
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values
    to_rgb = colour.models.RGB_COLOURSPACE_sRGB.matrix_XYZ_to_RGB
    stage = _cornell()
    for mat, surface in (("white", "floor"), ("red", "left_wall"), ("green", "right_wall")):
        prim = stage.GetPrimAtPath(f"/CornellBox/Materials/{mat}")
        r = np.interp(wl, prim.GetAttribute("cornell:spectrum:wavelengths_nm").Get(),
                      prim.GetAttribute("cornell:spectrum:values").Get())
        xyz = (d65 * r) @ xyz_bar / (d65 @ xyz_bar[:, 1])
        rho, _ = _surface(stage.GetPrimAtPath(f"/CornellBox/Geometry/{surface}"))
        np.testing.assert_allclose(to_rgb @ xyz, rho, atol=2e-5, err_msg=mat)
    prim = stage.GetPrimAtPath("/CornellBox/Materials/light")
    s = np.interp(wl, prim.GetAttribute("cornell:spectrum:wavelengths_nm").Get(),
                  prim.GetAttribute("cornell:spectrum:values").Get())
    xyz = s @ xyz_bar / xyz_bar[:, 1].sum()
    _, le = _surface(stage.GetPrimAtPath("/CornellBox/Geometry/light"))
    np.testing.assert_allclose(to_rgb @ xyz, le, rtol=1e-5)


def test_cornell_rect_light_matches_the_emissive_quad():
    stage = _cornell("rect_light")
    light = UsdLux.RectLight(stage.GetPrimAtPath("/CornellBox/Lights/CeilingLight"))
    m = np.array(light.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    # RectLight emits along its local -Z
    np.testing.assert_allclose(np.array([0, 0, -1.0, 0]) @ m, (0, -1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(np.array([0, 0, 0, 1.0]) @ m, (278.0, 548.7, 279.5, 1.0), atol=1e-4)
    assert light.GetWidthAttr().Get() == pytest.approx(130.0)
    assert light.GetHeightAttr().Get() == pytest.approx(105.0)
    np.testing.assert_allclose(np.array([1.0, 0, 0, 0]) @ m, (1, 0, 0, 0), atol=1e-12)   # width along world x
    assert not light.GetNormalizeAttr().Get()
    radiance = light.GetIntensityAttr().Get() * np.array(light.GetColorAttr().Get())
    np.testing.assert_allclose(radiance, CORNELL_DATA["derived_linear_srgb"]["light"]["linear_srgb"], rtol=1e-6)


def test_cornell_camera_is_the_published_one():
    stage = _cornell()
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/CornellBox/Camera"))
    m = np.array(cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    data = CORNELL_DATA["camera"]
    np.testing.assert_allclose((np.array([0, 0, 0, 1.0]) @ m)[:3], data["position"])
    np.testing.assert_allclose((np.array([0, 0, -1.0, 0]) @ m)[:3], data["direction"], atol=1e-12)  # looks down local -Z
    np.testing.assert_allclose((np.array([0, 1.0, 0, 0]) @ m)[:3], data["up"], atol=1e-12)
    # lens and filmback are in tenths of a stage unit: 35 mm -> 350 on a millimetre stage
    tenth_m = 0.1 * UsdGeom.GetStageMetersPerUnit(stage)
    assert cam.GetFocalLengthAttr().Get() * tenth_m == pytest.approx(data["focal_length_m"])
    assert cam.GetHorizontalApertureAttr().Get() * tenth_m == pytest.approx(data["film_width_height_m"][0])
    assert cam.GetVerticalApertureAttr().Get() * tenth_m == pytest.approx(data["film_width_height_m"][1])
    gf = cam.GetCamera(Usd.TimeCode.Default())
    assert gf.GetFieldOfView(Gf.Camera.FOVHorizontal) == pytest.approx(math.degrees(2 * math.atan(12.5 / 35)), rel=1e-5)


def test_cornell_builder_options(tmp_path):
    stage = _open(samples.cornell_box(tmp_path / "cb.usda", light="rect_light", light_offset=0.0))
    vset = stage.GetDefaultPrim().GetVariantSet("lightRepresentation")
    assert vset.GetVariantSelection() == "rect_light"
    vset.SetVariantSelection("emissive_mesh")
    (light,) = _world_faces(UsdGeom.Mesh(stage.GetPrimAtPath("/CornellBox/Geometry/light")))
    np.testing.assert_allclose(light[:, 1], 548.8, rtol=1e-7)
    with pytest.raises(SchemaError):
        samples.cornell_box(tmp_path / "bad.usda", light="sun")


# ---------------------------------------------------------------- analytic references

def _brute_irradiance_factor(p, height, emitter_half, blocker=None, n=800):
    """Midpoint-rule form factor from a downward-facing point at (p, height) to the emitter at z = 0,
    with an optional square blocker (centre_x, half, z) tested ray by ray."""
    t = (np.arange(n) + 0.5) / n * 2 * emitter_half - emitter_half
    qx, qy = np.meshgrid(t, t)
    dx, dy = qx - p[0], qy - p[1]
    r2 = dx * dx + dy * dy + height * height
    f = height * height / (np.pi * r2 * r2) * (2 * emitter_half / n) ** 2
    if blocker is not None:
        cx, half, zb = blocker
        s = (height - zb) / height          # fraction of the way from the point to the emitter
        bx, by = p[0] + dx * s, p[1] + dy * s
        f = np.where((np.abs(bx - cx) <= half) & (np.abs(by) <= half), 0.0, f)
    return f.sum()


@pytest.mark.parametrize("p", [(0.0, 0.0), (0.3, -0.2), (1.2, 0.7), (-1.5, 1.5)])
def test_parallel_squares_irradiance_matches_quadrature(p):
    e = samples.parallel_squares_irradiance(p, side=1.0, distance=1.0, emission=1 / math.pi)
    np.testing.assert_allclose(e, _brute_irradiance_factor(p, 1.0, 0.5), rtol=1e-4)


def test_parallel_squares_form_factor_is_the_mean_of_point_factors():
    # Gauss-Legendre average over the receiver of the point closed form (Howell B-3)
    # must equal the area closed form (Howell C-11): two independent formulas
    x, w = np.polynomial.legendre.leggauss(40)
    x, w = 0.5 * x, 0.5 * w
    gx, gy = np.meshgrid(x, x)
    f = samples.point_to_parallel_rectangle_form_factor(np.stack([gx, gy], axis=-1), (-0.5, -0.5), (0.5, 0.5), 1.0)
    mean = (f * np.outer(w, w)).sum()
    assert mean == pytest.approx(samples.parallel_squares_form_factor(side=1.0, distance=1.0), rel=1e-10)
    assert samples.parallel_squares_form_factor(side=1.0, distance=1.0) == pytest.approx(0.1998, abs=1e-4)


@pytest.mark.parametrize("shift", [0.0, 0.25])
@pytest.mark.parametrize("p", [(0.0, 0.0), (0.4, 0.1), (-0.9, 0.3), (1.3, -1.1)])
def test_emitter_with_blocker_irradiance_matches_ray_tested_quadrature(p, shift):
    e = samples.emitter_with_blocker_irradiance(p, blocker_shift=shift)
    ref = _brute_irradiance_factor(p, 1.0, 0.5, blocker=(shift, 0.25, 0.25), n=1200)
    np.testing.assert_allclose(e, ref, rtol=5e-3, atol=2e-5)


def test_analytic_references_accept_nd_input():
    pts = np.zeros((2, 3, 2))
    assert samples.parallel_squares_irradiance(pts).shape == (2, 3, 3)
    assert samples.emitter_with_blocker_irradiance(pts).shape == (2, 3, 3)
    np.testing.assert_allclose(samples.furnace_box_radiosity(reflectance=0.5, emission=1.0), 2 * math.pi)


# ---------------------------------------------------------------- thesis §5.6 scenes

def test_shadow_scenes_have_the_thesis_polygon_counts_and_face_the_light():
    from radiosity_usd.io.usd_reader import read_stage
    from radiosity_usd.meshing import face_normals

    for name, n_faces in (("box_under_light.usda", 90), ("chair_under_light.usda", 43)):
        scene = read_stage(SAMPLES_DIR / name)
        assert scene.n_faces == n_faces, name
        n = face_normals(scene)
        emit = np.any(scene.face_emission > 0, axis=1)
        assert emit.sum() == 1 and np.allclose(n[emit], [0, 0, -1])
        # every non-emitting face that lies below the light and looks up sees it in front
        light_c = scene.points[scene.face_vertices[scene.face_offsets[np.argmax(emit)]:scene.face_offsets[np.argmax(emit) + 1]]].mean(axis=0)
        for f in np.nonzero(~emit)[0]:
            idx = scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]
            c = scene.points[idx].mean(axis=0)
            if n[f][2] > 0.5:  # floors and tops face up, toward the light
                assert np.dot(light_c - c, n[f]) > 0, (name, f)
